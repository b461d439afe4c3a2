"""What another host in this process must do with PythonFMU binaries: release their state before unloading.

PythonFMU's binary frees its interpreter state twice when it is unloaded — at
``dlclose`` if the loader really unloads it, else at process exit (see
``cosim/fmu.py``).  ``cosim.fmu`` avoids it for the libraries it loads; a test
that runs the FMUs in another host in this process (libcosim) must do the same
for the libraries that host loaded, before the host frees them: measured, libcosim
unloaded the controller's binary when its execution was freed and kept the
plant's mapped until exit.  In a Python host PythonFMU does not own the
interpreter and its instances never use that state, so it may be released while
they are alive (a later instantiation makes a new one).
"""

from __future__ import annotations

import ctypes
import os

from cosim import fmu as fmu_module


def loaded_fmu_binaries() -> list[str]:
    """Paths of the FMU binaries (``.../binaries/linux64/*.so``) mapped into this process.

    A host that removed its extracted files leaves them mapped as ``PATH (deleted)``;
    the dynamic loader still knows them by ``PATH``.
    """
    paths = set()
    with open("/proc/self/maps") as maps:
        for line in maps:
            fields = line.split(maxsplit=5)
            if len(fields) == 6:
                path = fields[5].rstrip("\n").removesuffix(" (deleted)")
                if "/binaries/linux64/" in path and path.endswith(".so"):
                    paths.add(path)
    return sorted(paths)


def release_pythonfmu_state() -> int:
    """Call ``finalizePythonInterpreter`` of each loaded FMU binary that ``cosim.fmu`` is not using.

    Call it before the other host frees its instances (a Python host only: see
    the module's docstring).  Returns how many libraries were released.
    """
    released = 0
    for path in loaded_fmu_binaries():
        try:
            lib = ctypes.CDLL(path, mode=os.RTLD_NOLOAD)  # the copy already loaded, never a new one
        except OSError:
            continue  # unmapped in between
        if lib._handle in fmu_module._LIBRARY_USERS:
            continue  # an instance of ours is alive: cosim.fmu releases it when it closes
        finalize = getattr(lib, "finalizePythonInterpreter", None)
        if finalize is not None:
            finalize.argtypes, finalize.restype = [], None
            finalize()
            released += 1
    return released
