"""The build cache (runtime/bindings.py): who may own an entry, what is checked before a module
is loaded, broken entries rebuilt, killed builds cleaned, the ABI in the key, the size cap, and
builds on several threads at once (issue 13, items 4 and 5)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import cli
import generator
from conftest import EXAMPLES, ROOT
from generator.runtime import bindings
from generator.symbolic.designer import with_runtime

RIGID = EXAMPLES / "rigid_body.toml"


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    """An empty cache of this test's own."""
    path = tmp_path / "cache"
    monkeypatch.setenv("NHOA_GEN_CACHE", str(path))
    monkeypatch.delenv("NHOA_GEN_CACHE_MAX_MB", raising=False)
    return path


def variant(design, k: int):
    """A design whose package (and so cache key) is new to this test run."""
    return with_runtime(design, epsilon=0.5 - 0.001 * (k + 1) - 0.0001 * (os.getpid() % 97))


def entry_of(cache: Path) -> Path:
    [entry] = [p for p in cache.iterdir() if not p.name.startswith(".")]
    return entry


def module_of(entry: Path) -> Path:
    [so] = list((entry / "build").glob("*.so"))
    return so


# -- ownership and permissions --------------------------------------------------------------------
@pytest.mark.skipif(os.geteuid() != 0, reason="chown to another uid needs root")
def test_an_entry_owned_by_another_user_is_refused(cache, rigid_body):
    d = variant(rigid_body, 1)
    generator.build(d)
    entry = entry_of(cache)
    for path in [entry, *entry.rglob("*")]:
        os.chown(path, 12345, 12345, follow_symlinks=False)
    with pytest.raises(bindings.CacheError) as info:
        generator.build(d)
    message = str(info.value)
    assert "\n" not in message and "uid 12345" in message and str(entry) in message
    assert module_of(entry).stat().st_uid == 12345         # refused, not rebuilt over


@pytest.mark.parametrize("where", ["entry", "build", "module", "marker"])
def test_an_entry_writable_by_group_or_others_is_refused(cache, rigid_body, where):
    d = variant(rigid_body, 2)
    generator.build(d)
    entry = entry_of(cache)
    path = {"entry": entry, "build": entry / "build", "module": module_of(entry),
            "marker": entry / "built"}[where]
    path.chmod(path.stat().st_mode | (0o020 if where in ("entry", "marker") else 0o002))
    with pytest.raises(bindings.CacheError) as info:
        generator.build(d)
    assert "\n" not in str(info.value) and "writable by group or others" in str(info.value)


def test_an_entry_built_under_a_permissive_umask_is_usable(cache, rigid_body):
    """With umask 002 (common for user-private groups) the compiler's output would be group
    writable, and the entry refused on its next use: the build sets its own modes."""
    d = variant(rigid_body, 13)
    old = os.umask(0o002)
    try:
        generator.build(d)
    finally:
        os.umask(old)
    entry = entry_of(cache)
    assert all(not p.stat().st_mode & 0o022 for p in [entry, *entry.rglob("*")])
    assert np.all(np.isfinite(generator.build(d).step(d.spec.x0)))


def test_the_cli_refuses_a_writable_entry_in_one_line(tmp_path):
    env = {**os.environ, "NHOA_GEN_CACHE": str(tmp_path / "cache")}
    run = [sys.executable, "cli.py", "simulate", str(RIGID), "--duration", "1"]
    assert subprocess.run(run, cwd=ROOT, env=env, capture_output=True).returncode == 0
    entry = entry_of(tmp_path / "cache")
    entry.chmod(0o777)
    done = subprocess.run(run, cwd=ROOT, env=env, capture_output=True, text=True)
    assert done.returncode == 2 and done.stdout == ""
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "writable by group or others" in done.stderr


# -- broken entries are rebuilt (each in a fresh process, as a user would meet it) ---------------
@pytest.fixture(scope="module")
def built_cache(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("seed") / "cache"
    env = {**os.environ, "NHOA_GEN_CACHE": str(path)}
    subprocess.run([sys.executable, "cli.py", "simulate", str(RIGID), "--duration", "1"],
                   cwd=ROOT, env=env, check=True, capture_output=True)
    return path


def _truncate(entry: Path) -> None:
    so = module_of(entry)
    so.write_bytes(so.read_bytes()[: so.stat().st_size // 2])


def _flip_a_byte(entry: Path) -> None:
    so = module_of(entry)
    data = bytearray(so.read_bytes())
    data[len(data) // 2] ^= 0xFF
    so.write_bytes(bytes(data))


BREAK = {
    "truncated module": _truncate,                      # was SIGBUS (exit 135, no message)
    "empty module": lambda e: module_of(e).write_bytes(b""),       # was a traceback
    "missing module": lambda e: module_of(e).unlink(),             # was a traceback
    "altered module": _flip_a_byte,                     # loaded and run as it was
    "missing marker": lambda e: (e / "built").unlink(),            # was exit 2 on every run
    "garbage marker": lambda e: (e / "built").write_text("{not json"),
    "marker of another key": lambda e: (e / "built").write_text(json.dumps(
        {**json.loads((e / "built").read_text()), "key": "other"})),
}


@pytest.mark.parametrize("how", list(BREAK))
def test_a_broken_entry_is_rebuilt(built_cache, tmp_path, how):
    cache = tmp_path / "cache"
    shutil.copytree(built_cache, cache, symlinks=True)
    entry = entry_of(cache)
    BREAK[how](entry)
    env = {**os.environ, "NHOA_GEN_CACHE": str(cache)}
    done = subprocess.run([sys.executable, "cli.py", "simulate", str(RIGID), "--duration", "1"],
                          cwd=ROOT, env=env, capture_output=True, text=True)
    assert done.returncode == 0 and done.stderr == "", done.stderr[-2000:]
    assert "2 of 2 intervals" in done.stdout
    record = json.loads((entry / "built").read_text())
    so = module_of(entry)
    assert record["key"] == entry.name and record["size"] == so.stat().st_size
    assert record["sha256"] == bindings._sha256(so)


def test_a_killed_builds_temporary_directory_is_removed(cache, rigid_body):
    """A build killed midway leaves `.<key>.<random>`: the next build of that key removes it,
    and any build removes one whose key's lock is free; one whose lock is held stays."""
    d = variant(rigid_body, 3)
    generator.build(d)
    key = entry_of(cache).name
    other, busy = "other-double-0123456789abcdef", "busy-float-0123456789abcdef-cpython-311"
    mine, free, locked = cache / f".{key}.k1ll3d_x", cache / f".{other}.a1b2c3d4", \
        cache / f".{busy}.e5f6g7h8"
    for path in (mine, free, locked):
        (path / "build").mkdir(parents=True)
    with bindings._locked(cache, busy) as held:
        assert held
        generator.build(d)
    assert not mine.exists() and not free.exists() and locked.exists()


def test_nothing_but_nhoa_gens_own_entries_is_touched(cache, rigid_body, monkeypatch, capsys):
    """NHOA_GEN_CACHE may point at a directory with other things in it: builds, the eviction
    and `cache clear` touch only names of entries and of temporary build directories."""
    cache.mkdir(parents=True)
    keep = [cache / "notes", cache / ".git", cache / ".config.d", cache / "rigid_body-double-x"]
    for path in keep:
        (path / "sub").mkdir(parents=True)
        (path / "sub" / "file").write_text("mine")
    monkeypatch.setenv("NHOA_GEN_CACHE_MAX_MB", "0.000001")        # evict all it may
    generator.build(variant(rigid_body, 11))
    generator.build(variant(rigid_body, 12))
    assert len(bindings.entries()) == 1                 # the one just built stays
    assert cli.main(["cache", "clear"]) == 0
    assert bindings.entries() == []
    assert all((path / "sub" / "file").read_text() == "mine" for path in keep)


# -- the key ---------------------------------------------------------------------------------------
def test_the_key_names_the_interpreters_abi(cache, rigid_body, monkeypatch):
    d = variant(rigid_body, 4)
    generator.build(d)
    tag = bindings.abi_tag()
    assert sys.implementation.cache_tag in tag and entry_of(cache).name.endswith(tag)
    real = bindings.sysconfig.get_config_var
    monkeypatch.setattr(bindings.sysconfig, "get_config_var",
                        lambda name: (".cpython-399-other.so" if name == "EXT_SUFFIX"
                                      else real(name)))
    assert bindings.abi_tag() != tag


# -- the size cap and `cache info|clear` -----------------------------------------------------------
def test_least_recently_used_entries_are_evicted_beyond_the_cap(cache, rigid_body, monkeypatch):
    a, b, c = (variant(rigid_body, k) for k in (5, 6, 7))
    generator.build(a)
    size = bindings.entries()[0].bytes
    monkeypatch.setenv("NHOA_GEN_CACHE_MAX_MB", str(2.5 * size / 2**20))   # room for two
    key_a = entry_of(cache).name
    time.sleep(0.02)
    generator.build(b)
    key_b = next(e.key for e in bindings.entries() if e.key != key_a)
    time.sleep(0.02)
    generator.build(a)                                  # a is now more recent than b
    time.sleep(0.02)
    ctl = generator.build(c)
    keys = {e.key for e in bindings.entries()}
    assert key_a in keys and key_b not in keys and len(keys) == 2
    assert sum(e.bytes for e in bindings.entries()) <= bindings.cache_max_bytes()
    assert np.all(np.isfinite(ctl.step(c.spec.x0)))


def test_the_default_cap_is_documented():
    readme = (ROOT / "README.md").read_text()
    assert bindings.CACHE_MAX_MB == 200 and "NHOA_GEN_CACHE_MAX_MB" in readme
    assert f"{bindings.CACHE_MAX_MB} MB" in readme


def test_cache_info_and_clear(cache, rigid_body, capsys):
    generator.build(variant(rigid_body, 8))
    key = entry_of(cache).name
    assert cli.main(["cache", "info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["directory"] == str(cache) and [e["key"] for e in info["entries"]] == [key]
    assert info["bytes"] == sum(f.stat().st_size for f in (cache / key).rglob("*") if f.is_file())
    assert info["max_bytes"] == bindings.CACHE_MAX_MB * 2**20
    assert cli.main(["cache", "clear"]) == 0
    assert "removed 1 entries" in capsys.readouterr().out
    assert not (cache / key).exists()
    assert cli.main(["cache", "info"]) == 0
    assert "0 entries" in capsys.readouterr().out


def test_a_bad_cap_is_one_line(cache, monkeypatch, capsys):
    monkeypatch.setenv("NHOA_GEN_CACHE_MAX_MB", "lots")
    assert cli.main(["cache", "info"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "NHOA_GEN_CACHE_MAX_MB" in err


# -- threads ---------------------------------------------------------------------------------------
def test_concurrent_builds_succeed_and_never_move_the_working_directory(cache, rigid_body,
                                                                        rolling_disc):
    """Four threads build at once (two of them the same new design, the others different ones):
    every build succeeds and steps like a serial build, and another thread's os.getcwd() never
    changes (cffi's compile chdir()s the whole process into its temporary directory)."""
    same = variant(rigid_body, 9)
    designs = [same, same, variant(rolling_disc, 9), with_runtime(variant(rigid_body, 10))]
    precisions = ["double", "double", "double", "float"]
    cwd = os.getcwd()
    seen: set[str] = set()
    stop = threading.Event()
    barrier = threading.Barrier(len(designs))
    results: list = [None] * len(designs)

    def watch() -> None:
        while not stop.is_set():
            seen.add(os.getcwd())

    def work(k: int) -> None:
        barrier.wait()
        try:
            results[k] = generator.build(designs[k], precisions[k])
        except BaseException as exc:                    # reported below, with the others
            results[k] = exc

    watcher = threading.Thread(target=watch)
    watcher.start()
    threads = [threading.Thread(target=work, args=(k,)) for k in range(len(designs))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    stop.set()
    watcher.join()
    assert seen == {cwd}, seen
    failed = [r for r in results if isinstance(r, BaseException)]
    assert not failed, failed
    assert results[0].package == results[1].package
    assert len({str(r.package) for r in results}) == 3
    for d, p, ctl in zip(designs, precisions, results):
        x = d.spec.x0
        assert np.array_equal(ctl.step(x), generator.build(d, p).step(x))


def test_a_compile_error_is_one_line_and_leaves_nothing(cache, rigid_body):
    from generator.codegen import package as codegen

    files = codegen.render(variant(rigid_body, 14), "double")
    files["rigid_body.c"] += "\n#error planted failure\n"
    with pytest.raises(bindings.BuildError) as info:
        bindings.build_package(files)
    message = str(info.value)
    assert "\n" not in message and "planted failure" in message
    assert "rigid_body.c" in message and str(cache) not in message
    assert [p.name for p in cache.iterdir() if not p.name.endswith(".lock")] == []
