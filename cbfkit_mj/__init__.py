"""cbfkit-mj: control barrier functions in JAX, with a MuJoCo/MJX lab for the Toyota HSR."""

__version__ = "0.1.0"
