"""Parameter sweeps, in pieces: the ``grid`` and its cells, the cells as ``ray`` tasks, and the
``outputs`` (tables, report, plots); :mod:`cbfkit_mj.sweep` runs the cells, re-exports the
public API and adds the ``cbfkit-mj sweep`` command."""
