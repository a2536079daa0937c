"""Falsification of the HSR requirements, in pieces: the behaviour ``space``, one candidate's
``trial``, the ``search`` methods and the ``report``; :mod:`cbfkit_mj.falsify` re-exports the
public API and adds the ``cbfkit-mj falsify`` command."""
