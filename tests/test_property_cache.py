"""The on-disk cache of CoolProp-derived arrays: hits equal rebuilds, damage is repaired."""

import os

import numpy as np

from plant import property_cache
from plant.properties import RefrigerantTables, build_table_arrays


def test_cache_hit_equals_fresh_build_and_skips_the_builder(tmp_path, monkeypatch):
    monkeypatch.setenv("ACSTUDY_CACHE_DIR", str(tmp_path))
    calls = []

    def build():
        calls.append(1)
        return {"a": np.arange(5.0), "b": np.array(3.0)}

    first = property_cache.cached_arrays("demo", {"k": 1}, build)
    second = property_cache.cached_arrays("demo", {"k": 1}, build)
    assert len(calls) == 1
    np.testing.assert_array_equal(first["a"], second["a"])
    property_cache.cached_arrays("demo", {"k": 2}, build)  # another key, another entry
    assert len(calls) == 2


def test_damaged_entry_is_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("ACSTUDY_CACHE_DIR", str(tmp_path))
    path = property_cache.entry_path("demo", {"k": 1})
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"garbage")
    out = property_cache.cached_arrays("demo", {"k": 1}, lambda: {"a": np.ones(2)})
    np.testing.assert_array_equal(out["a"], np.ones(2))
    assert np.load(path)["a"].tolist() == [1.0, 1.0]


def test_unwritable_cache_only_costs_the_rebuild(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setenv("ACSTUDY_CACHE_DIR", str(blocker / "cache"))
    out = property_cache.cached_arrays("demo", {"k": 1}, lambda: {"a": np.zeros(3)})
    assert out["a"].shape == (3,)


def test_cached_tables_equal_a_fresh_coolprop_build(tmp_path, monkeypatch):
    monkeypatch.setenv("ACSTUDY_CACHE_DIR", str(tmp_path))
    cached = RefrigerantTables("R134a")   # builds and stores
    again = RefrigerantTables("R134a")    # loads
    fresh = build_table_arrays("R134a")
    np.testing.assert_array_equal(again.columns["h_g"], fresh["h_g"])
    np.testing.assert_array_equal(again.isentropic_rise_table, fresh["isentropic_rise"])
    assert cached.saturation(500.0) == again.saturation(500.0)


def test_compiled_code_is_cached_per_version_of_the_plant_and_mpc_sources(tmp_path):
    """numba checks a cached function against its own file only; acstudy keys the whole cache
    by the sources of both packages, so an edit to any module (a kernel another file inlines)
    compiles afresh, and an unchanged tree finds its cache again."""
    import shutil
    from pathlib import Path
    import numba.core.config
    import plant
    root = Path(plant.__file__).resolve().parents[1]
    assert numba.core.config.CACHE_DIR == str(plant.compiled_cache_dir())
    if not os.environ.get("NUMBA_CACHE_DIR"):
        assert Path(numba.core.config.CACHE_DIR).parent == property_cache.cache_dir() / "numba"
    for package in plant.COMPILED_PACKAGES:
        shutil.copytree(root / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__", "data", "presets", "identified"))
    before = plant.sources_digest(tmp_path)
    assert before == plant.sources_digest(root)
    kernels = tmp_path / "mpc" / "kernels.py"
    kernels.write_text(kernels.read_text() + "\n# an edit\n")
    assert plant.sources_digest(tmp_path) != before


def test_a_copy_of_the_sources_elsewhere_finds_the_same_compiled_cache(tmp_path):
    """numba names a cache sub-folder by the source file's absolute path, so each clone compiled
    afresh; acstudy's locator names it by the package, under the folder the sources' digest
    names: the same sources anywhere (a fresh clone, files of another mtime) use one cache."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path
    import numba.core.caching
    import numba.core.config
    import plant
    from mpc import rollout
    root = Path(plant.__file__).resolve().parents[1]
    for package in plant.COMPILED_PACKAGES:
        shutil.copytree(root / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    probe = ("import numba.core.caching, plant; from mpc import rollout; "
             "print(plant.__file__); print(numba.core.caching.FunctionCache(rollout.rollout_qp_step.py_func)._cache_path)")
    here = numba.core.caching.FunctionCache(rollout.rollout_qp_step.py_func)._cache_path
    assert here == str(Path(numba.core.config.CACHE_DIR) / "mpc")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    there = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=120)
    assert there.returncode == 0, there.stderr
    source, cache = there.stdout.split()
    assert Path(source).parent.parent == tmp_path and cache == here


def test_compiled_code_cache_falls_back_to_a_private_keyed_folder(tmp_path, monkeypatch):
    """With the acstudy cache unwritable, numba's cache goes to a folder of the temporary folder
    that only this user can write (the cache holds pickles), still keyed by the sources."""
    import stat
    from pathlib import Path
    import numba.core.config
    import plant
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("ACSTUDY_CACHE_DIR", str(blocker / "cache"))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", None)
    previous = numba.core.config.CACHE_DIR
    try:
        plant._point_numba_cache()
        chosen = Path(numba.core.config.CACHE_DIR)
    finally:
        numba.core.config.CACHE_DIR = previous
    digest = plant.compiled_cache_dir().name
    assert chosen == tmp_path / f"acstudy-numba-{os.getuid()}" / digest
    mode = chosen.parent.stat().st_mode
    assert not mode & (stat.S_IWGRP | stat.S_IWOTH | stat.S_IRWXO)


def test_no_compiled_kernel_carries_numbas_slice_assignment_error_message():
    """An array assigned into a slice or a row (``a[:] = b``, ``a[i] = row``) makes numba compile
    its shape-mismatch message, f-strings of both shapes: ~5 s of a cold compile. The kernels
    copy through :func:`mpc.kernels.copy_into` instead. Every compiled function in this install's
    cache (this version of the sources) names the message's overload if one of them does."""
    import dataclasses
    from pathlib import Path

    import numba.core.config

    from study.config import ResolvedConfig
    from study.loop.build import run_one
    cfg = ResolvedConfig()
    plant = dataclasses.replace(cfg.plant, simulation=dataclasses.replace(cfg.plant.simulation, run_length_s=5))
    cfg = dataclasses.replace(cfg, plants={"external": plant})
    for controller, clutch in (("baseline", "relaxed"), ("full", "relaxed"), ("full-setpoint", "relaxed"),
                               ("clutch-only", "exact"), ("full", "patterns")):
        run_one(cfg, controller, clutch)   # compiled now, or loaded from the cache
    compiled = list(Path(numba.core.config.CACHE_DIR).rglob("*.nbc"))
    assert len(compiled) >= 20
    assert [f.name for f in compiled if b"raise_with_shape_context" in f.read_bytes()] == []


def test_compiled_code_of_versions_long_unused_is_pruned_beyond_the_last_used(tmp_path):
    """Each version of the sources leaves a compiled-code folder; the import that chooses one
    marks it used and removes the others unused for PRUNE_AFTER_DAYS beyond the KEEP_VERSIONS
    used last. Folders not named like a version are never touched."""
    import plant
    day = 86400.0
    now = 1_000_000_000.0
    versions = []
    for i, age in enumerate((0, 1, 2, 3, 4, 5, 6, 20, 40, 50, 60, 70)):   # days since last used
        folder = tmp_path / f"{i:016x}"
        (folder / "mpc").mkdir(parents=True)
        os.utime(folder, (now - age * day, now - age * day))
        versions.append(folder)
    other = tmp_path / "not-a-version"
    other.mkdir()
    os.utime(other, (0.0, 0.0))
    in_use = versions[11]   # the oldest, chosen again now
    removed = plant.prune_compiled_caches(in_use, now_s=now)
    # in use (now) and the seven used last are kept; of the rest only those unused > 30 days go,
    # not the one of 20 days
    assert sorted(removed) == sorted(versions[8:11])
    assert all(v.exists() for v in versions[:8]) and in_use.exists() and other.exists()
    assert in_use.stat().st_mtime == now
    assert plant.prune_compiled_caches(tmp_path / "0123456789abcdef", now_s=now) == []   # missing
    fresh = tmp_path / "acstudy-numba-0123456789abcdef-x1y2"   # a process's fresh temporary folder
    fresh.mkdir()
    assert plant.prune_compiled_caches(fresh, now_s=now) == []
    prefixed = tmp_path / "user"   # under a user's NUMBA_CACHE_DIR only acstudy-<digest> folders count
    for i in range(10):
        (prefixed / f"acstudy-{i:016x}").mkdir(parents=True)
        os.utime(prefixed / f"acstudy-{i:016x}", (0.0, 0.0))
    (prefixed / f"{0:016x}").mkdir()
    os.utime(prefixed / f"{0:016x}", (0.0, 0.0))
    removed = plant.prune_compiled_caches(prefixed / f"acstudy-{0:016x}", now_s=now)
    assert len(removed) == 2 and all(r.name.startswith("acstudy-") for r in removed)
    assert (prefixed / f"{0:016x}").exists()
