"""What every package of the toolkit shares and nothing else: errors a user can act on
(`common.errors`), atomic writes (`common.atomic`), the one JSON-object reader
(`common.json_files`), typed configuration with ``key=value`` overrides (`common.config`) and
output folders (`common.output_dir`). It imports nothing of the project."""
