"""What every package of the toolkit shares and nothing else: errors a user can act on
(`common.errors`), atomic writes (`common.atomic`), the safe reader of user files
(`common.json_files`: regular files only, a size cap, bounded JSON), typed configuration with
``key=value`` overrides (`common.config`), output folders (`common.output_dir`: new or own
folders, sanitised names) and the one-writer-per-folder lock (`common.locks`). It imports nothing
of the project."""
