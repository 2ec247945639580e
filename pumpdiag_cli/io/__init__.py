"""Everything that touches files: run folders and atomic writes (:mod:`.runfolder`), the
manifest (:mod:`.manifests`), tables (:mod:`.tablefiles`), figures (:mod:`.figurefiles`), model
files (:mod:`.modelfiles`), measurement files (:mod:`.measurementfiles`, :mod:`.ingest`) and
the trained-model cache (:mod:`.model_cache`). The core never imports this package."""
