"""Exit codes of every command line of the project (``tiltsitl`` and ``tilt-gcs``), after the shell's
conventions: 0 done, 1 the work failed (no vehicle, link lost, a run that crashed), 2 bad usage or input
(a typo in a file, an unknown parameter), 128 + SIGINT when interrupted."""

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
