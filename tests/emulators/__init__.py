"""The pty emulators moved to ``hardware.emulators`` (so an installed checkout can run
``curiosom bench hardware``). This package only keeps the old import paths working:
``tests.emulators``, ``tests.emulators.ax12``, ``.arduino`` and ``.pty`` are the very same
module objects as their ``hardware.emulators`` counterparts."""
from __future__ import annotations

import sys

from hardware.emulators import *  # noqa: F401,F403
from hardware.emulators import __all__ as __all__  # noqa: F401
from hardware.emulators import arduino, ax12, pty

for _mod in (arduino, ax12, pty):
    sys.modules[f"{__name__}.{_mod.__name__.rsplit('.', 1)[1]}"] = _mod
