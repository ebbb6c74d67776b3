"""The files and the signals of a training run: a reserved run folder, atomic saves with a fallback, checkpoints that
carry the callbacks' state and their continuation (:mod:`sb3_mapd.runs.folder`), and SIGINT / SIGTERM ending
training with a save (:mod:`sb3_mapd.runs.signals`). Used by ``python -m sb3_mapd train``."""
