"""The compiled compositing kernel says once, with the compiler's words, why it is missing."""

from __future__ import annotations

import logging
import stat

from gtr.splat import kernel


def test_a_kernel_that_fails_to_build_is_reported_once_with_the_compilers_message(tmp_path, monkeypatch, caplog):
    broken = tmp_path / "cc"
    broken.write_text("#!/bin/sh\necho 'composite.c:1: error: no OpenMP here' >&2\nexit 1\n")
    broken.chmod(broken.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("CC", str(broken))
    monkeypatch.setenv("GTR_CACHE", str(tmp_path / "cache"))  # nothing built before
    monkeypatch.delenv("GTR_NO_KERNEL", raising=False)
    kernel.load.cache_clear()
    try:
        with caplog.at_level(logging.WARNING, logger="gtr"):
            assert kernel.load() is None and not kernel.available()
            assert kernel.load() is None
        said = [r.getMessage() for r in caplog.records if "compositing kernel is unavailable" in r.getMessage()]
        assert len(said) == 1, said
        assert "no OpenMP here" in said[0] and str(broken) in said[0] and "4-50x slower" in said[0]
        monkeypatch.setenv("CC", str(tmp_path / "missing-cc"))
        monkeypatch.setattr(kernel.shutil, "which", lambda name: None)
        monkeypatch.delenv("CC")
        kernel.load.cache_clear()
        with caplog.at_level(logging.WARNING, logger="gtr"):
            assert kernel.load() is None
        assert any("no C compiler found" in r.getMessage() for r in caplog.records)
    finally:
        kernel.load.cache_clear()  # the next test builds (or finds) the real kernel again
