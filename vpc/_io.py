"""The former private name of :mod:`vpc.files`, kept for the modules that still import it
(vpc.train, vpc.planning); new code imports :mod:`vpc.files`."""

from .files import (LockedError, atomic_write, atomic_write_json, atomic_write_text,  # noqa: F401
                    check_writable, exclusive_lock, remove_stale_tmp)
