"""The HSR lab: the MuJoCo scene, the physics backends (MJX, MuJoCo C), the closed loop, Monte
Carlo, the sweep, falsification and the recording. Import the modules themselves
(``from cbfkit_mj.hsr import closed_loop``); this package re-exports nothing, so importing one
module never drags in the others (and no module imports itself back through it)."""
