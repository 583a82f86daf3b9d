"""One scene of the shot jet: validated scene in, result out."""

import hashlib
from pathlib import Path


def drop_stale_machine_code(here: Path) -> str:
    """numba keys each cached function on its own source file only, so a kernel that inlines
    the drag law would keep its old machine code after drag.py alone changes: silently wrong
    results. Stamp the in-tree cache with a hash of every solver source and drop the cached
    code when the hash changes (a fresh install or clone has no cache to drop). Returns the
    hash."""
    cache = here / "__pycache__"
    digest = hashlib.sha256()
    for source in sorted(here.glob("*.py")):
        digest.update(source.read_bytes())
    stamp = cache / "numba-sources.sha256"
    try:
        if stamp.exists() and stamp.read_text() == digest.hexdigest():
            return digest.hexdigest()
        for compiled in [*cache.glob("*.nbi"), *cache.glob("*.nbc")]:
            compiled.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest.hexdigest())
    except OSError:  # a read-only install: numba caches elsewhere, and installs replace files
        pass
    return digest.hexdigest()


# the solver's version for stored results: a study reuses a run only from the same sources
SOURCE_HASH = drop_stale_machine_code(Path(__file__).parent)[:16]

from solver.result import SimulationResult  # noqa: E402
from solver.scene import Scene, SceneError, SceneWarning, load_scene  # noqa: E402
from solver.simulation import simulate  # noqa: E402

__all__ = ["simulate", "load_scene", "Scene", "SceneError", "SceneWarning", "SimulationResult",
           "SOURCE_HASH"]
