"""Stage 7: C source and model descriptions rendered from the templates, compiled into FMUs."""
