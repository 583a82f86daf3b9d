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


def lock_numba_cache_saves() -> None:
    """numba saves a cache entry by reading its function's index, adding the entry and writing
    the index back, unlocked: two processes saving different specialisations of one function at
    once (the runner compiles two on two workers) can both claim data file 1, and the index
    then points one specialisation at the other's machine code. Serialise the saves on a lock
    file in the cache folder (POSIX flock; elsewhere, or if it cannot open, numba's own way)."""
    try:
        import fcntl

        from numba.core.caching import IndexDataCacheFile
    except ImportError:
        return
    save = IndexDataCacheFile.save
    if getattr(save, "locked", False):
        return

    def locked_save(self, key, data) -> None:
        try:
            lock = open(Path(self._cache_path) / "numba-save.lock", "a")  # noqa: SIM115
        except OSError:
            return save(self, key, data)
        with lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
            save(self, key, data)

    locked_save.locked = True
    IndexDataCacheFile.save = locked_save


lock_numba_cache_saves()
# the solver's version for stored results: a study reuses a run only from the same sources
SOURCE_HASH = drop_stale_machine_code(Path(__file__).parent)[:16]

from solver.result import SimulationResult  # noqa: E402
from solver.scene import Scene, SceneError, SceneWarning, load_scene  # noqa: E402
from solver.simulation import simulate  # noqa: E402

__all__ = ["simulate", "load_scene", "Scene", "SceneError", "SceneWarning", "SimulationResult",
           "SOURCE_HASH"]
