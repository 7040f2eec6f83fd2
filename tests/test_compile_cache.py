"""The NMPC compile cache loads only libraries it built itself, from a folder only the user may write
(issue 11, last row: any .so with the expected name was loaded unchecked)."""

import os

import casadi as ca
import pytest

from flexbee_opt.control import compiled
from flexbee_opt.control.compiled import UnsafeCache, compile_functions


def square_plus_one():
    x = ca.SX.sym("x")
    return ca.Function("square_plus_one", [x], [x * x + 1])


def build(cache):
    (function,) = compile_functions([square_plus_one()], "cache_probe", cache)
    return function, next(cache.glob("cache_probe_*.so"))


def test_a_library_is_reused_only_while_its_recorded_checksum_matches(tmp_path):
    cache = tmp_path / "cache"
    function, library = build(cache)
    assert float(function(3.0)) == 10.0
    record = library.with_name(library.name + ".sha256")
    assert record.read_text().strip() == compiled._sha256(library)
    built = library.stat().st_mtime_ns
    build(cache)
    assert library.stat().st_mtime_ns == built  # loaded from the cache, not rebuilt
    for content in (library.read_bytes()[:100], b"\x7fELF not ours" * 100):  # truncated, foreign
        # a new file put in its place (writing into the loaded library itself would crash this process)
        swap = tmp_path / "swap"
        swap.write_bytes(content)
        os.replace(swap, library)
        function, again = build(cache)
        assert again == library and float(function(3.0)) == 10.0  # rebuilt, then loaded
        assert record.read_text().strip() == compiled._sha256(library)
    record.unlink()  # no record: not trusted either
    build(cache)
    assert record.exists()


def test_new_cache_folder_is_private(tmp_path):
    cache = tmp_path / "new"
    build(cache)
    assert cache.stat().st_mode & 0o777 == 0o700


def test_a_cache_others_may_write_is_refused(tmp_path):
    cache = tmp_path / "shared"
    cache.mkdir()
    os.chmod(cache, 0o777)
    with pytest.raises(UnsafeCache, match="writable by group or others"):
        build(cache)


def test_a_cache_of_another_user_is_refused(tmp_path, monkeypatch):
    cache = tmp_path / "theirs"
    cache.mkdir(mode=0o700)
    monkeypatch.setattr(compiled.os, "getuid", lambda: os.stat(cache).st_uid + 1)
    with pytest.raises(UnsafeCache, match="belongs to uid"):
        build(cache)


def test_an_empty_cache_variable_means_the_default_not_the_working_folder(monkeypatch, tmp_path):
    monkeypatch.setenv("FLEXBEE_OPT_CACHE", "")
    monkeypatch.setenv("HOME", str(tmp_path))
    assert compiled.default_cache_dir() == tmp_path / ".cache" / "flexbee-opt"
