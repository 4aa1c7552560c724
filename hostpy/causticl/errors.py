"""Error types that map to the command line's exit statuses (README, "Command line")."""


class CausticlError(Exception):
    """Base class. `exit_code` is what the CLI returns for it."""

    exit_code = 1


class InputError(CausticlError):
    """Bad usage or bad input: a scene file, a mesh, a texture, an option. Exit 2."""

    exit_code = 2


class DeviceError(CausticlError):
    """No usable device, a kernel that does not build, or too little device memory. Exit 3."""

    exit_code = 3


class InputWarning(UserWarning):
    """Input that renders, but not as its author likely meant (a scene without any light's
    power): the CLI prints it as one `causticl: warning:` line."""
