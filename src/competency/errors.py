"""The library's exceptions. The CLI prints their message on one line and exits non-zero."""


class CompetencyError(Exception):
    """Base of every error the library raises on purpose."""


class InputError(CompetencyError, ValueError):
    """Bad input from the user: a wrong shape, a NaN, a non-positive size."""


class ContractError(InputError):
    """A user's world model, policy or task broke its protocol (a wrong shape from
    ``step``, NaN actions, a criterion of the wrong dtype); the message names the broken
    contract in one line (`competency.testing` checks them up front)."""


class UnknownNameError(CompetencyError, KeyError):
    """An env, variant, model or agent name that no registry holds."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class FileFormatError(CompetencyError, ValueError):
    """A file that is missing, corrupt, of another format version or for another env."""


class StorageError(CompetencyError, OSError):
    """The operating system refused to read or write a file: no space left, permission
    denied, a read-only filesystem, an I/O error. The message names the path and the cause;
    ``errno`` and ``filename`` are the refusal's own."""

    def __init__(self, message: str, errno: int | None = None, filename: str | None = None):
        super().__init__(message)
        self.errno, self.filename = errno, filename

    def __str__(self) -> str:  # OSError would prefix "[Errno n]"
        return str(self.args[0]) if self.args else ""


def unknown(kind: str, name: str, known: object) -> UnknownNameError:
    """An `UnknownNameError` that lists the names that do exist."""
    return UnknownNameError(f"unknown {kind} {name!r}; choose one of: {', '.join(sorted(known))}")
