"""The allocator setting both scripts apply: on glibc it takes, and it can be turned off."""

from __future__ import annotations

import os
import platform

import pytest

from msrs_torchrl.allocator import keep_freed_memory


def test_off_switch(monkeypatch):
    monkeypatch.setenv("MSRS_KEEP_FREED_MEMORY", "0")
    assert keep_freed_memory() is False


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_takes_on_glibc_and_reaches_child_processes(monkeypatch):
    monkeypatch.delenv("MSRS_KEEP_FREED_MEMORY", raising=False)
    for name in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_"):
        monkeypatch.setenv(name, "unset")  # recorded, so monkeypatch restores the original
        monkeypatch.delenv(name)
    assert keep_freed_memory() is True
    assert os.environ["MALLOC_MMAP_THRESHOLD_"] == os.environ["MALLOC_TRIM_THRESHOLD_"] == str(1 << 30)
