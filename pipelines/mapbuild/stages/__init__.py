"""The stages of `pomp-build-map`, one module each, in the order the orchestrator
(`pipelines.mapbuild.orchestrator`) runs them: ingest, refine, reconstruct, slice, visibility,
quality, rrd. Each has ``run(...)`` and names the files it writes."""
