"""Generated data the package ships, kept out of the code packages (installed as ``wheelleg.data``).

``speed_bound/``: the committed speed-and-stroke bounds of the built-in courses and the diagonal's frontier
(:mod:`wheelleg.eval.course_bounds` reads them before the user's cache). Each file is a computation's result,
named by the key of everything it depends on; to rebuild one, delete it and run its command with the user's
cache pointed here, e.g. ``WHEELLEG_CACHE_DIR=data/speed_bound wheelleg speed-bound --scenario course-paper``
(``--scenario course-diagonal --knot-s 0.05 --max-iterations 12`` and ``--frontier`` for the others, as
``docs/bound.md`` says).
"""
