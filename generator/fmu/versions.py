"""The FMI versions an FMU is generated for (light: the CLI's parser reads them)."""

#: the first is the default (`lpvfmu generate --fmi`)
FMI_VERSIONS = (2, 3)
DEFAULT_FMI_VERSION = FMI_VERSIONS[0]
