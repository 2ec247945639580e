"""The one sweep engine: plans, chunks, ``--resume`` and the join (:mod:`.engine`), and where
the chunks run: this process, worker processes, or a Dask cluster (:mod:`.backends`)."""
