"""Shared fixtures: robot builders and the bridge to the independent scipy reference."""

import os
import sys
from pathlib import Path

import numpy as np
import pytest

import ctr_casadi
from ctr_casadi import Robot, Section, Tube
from ctr_casadi.backend import compiled

#: Unless the environment says otherwise, the suite runs on the CasADi VM, and compiles
#: only where a test asks for it (the tests of the compiled path set CTR_CASADI_COMPILE
#: themselves and check compiled == VM): compiling every family and IPOPT problem the
#: suite meets in the background would take most of CI's two cores, on its cold cache.
#: What is compiled uses flags with the defaults' arithmetic (-O3), several times faster
#: to compile.
os.environ.setdefault("CTR_CASADI_COMPILE", "never")
os.environ.setdefault("CTR_CASADI_CFLAGS", "-O1")
os.environ.setdefault("CTR_CASADI_NLP_CFLAGS", "-O0")

#: The checkout under test (the package these tests import, wherever ``ctr_casadi`` is
#: installed).
ROOT = str(Path(ctr_casadi.__file__).resolve().parents[1])
#: The `ctr` console script as a subprocess (what the installed ``ctr`` runs) of the checkout
#: under test, isolated from the current directory and the environment (``-I``).
CTR = [sys.executable, "-I", "-c", f"import sys; {ROOT!r} in sys.path or sys.path.insert(0, {ROOT!r}); "
       "from ctr_casadi.cli.main import entry; entry()"]


def straight_tube(length=0.2, kxy=0.02, kz=None):
    return Robot(tubes=(Tube("t", (Section(length, (0.0, 0.0), kxy, kz or kxy / 1.3),)),))


def curved_tubes(specs):
    """Robot from [(length, curved_length, (ux, uy), kxy, kz), ...] outermost first."""
    tubes = []
    for i, (length, curved, u, kxy, kz) in enumerate(specs):
        secs = []
        if length > curved:
            secs.append(Section(length - curved, (0.0, 0.0), kxy, kz))
        if curved > 0:
            secs.append(Section(curved, tuple(u), kxy, kz))
        tubes.append(Tube(f"t{i + 1}", tuple(secs)))
    return Robot(tubes=tuple(tubes))


def spy(monkeypatch, owner, name: str) -> list:
    """Record the positional arguments of every call of ``owner.name`` (still called)."""
    calls = []
    real = getattr(owner, name)

    def recording(*args, **kwargs):
        calls.append(args)
        return real(*args, **kwargs)
    monkeypatch.setattr(owner, name, recording)
    return calls


@pytest.fixture
def terminal(capsys, monkeypatch):
    """stderr is a terminal (as for a user at a shell) and bars show at once: what long work
    shows of its progress reaches ``capsys``'s err."""
    from ctr_casadi.backend import progress
    monkeypatch.setattr(progress, "DELAY", 0.0)
    monkeypatch.setattr(progress, "interactive", lambda: True)
    return capsys


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    """A private disk cache, quick compiles, nothing compiled unless a test asks, and no
    families left over between tests (the tests of the compiled path)."""
    monkeypatch.setenv("CTR_CASADI_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CTR_CASADI_CFLAGS", "-O0")  # compiles ~3x faster; same arithmetic
    monkeypatch.setenv("CTR_CASADI_NLP_CFLAGS", "-O0")
    monkeypatch.setenv("CTR_CASADI_COMPILE", "never")
    monkeypatch.delenv("CTR_CASADI_CC", raising=False)
    compiled.reset()
    yield tmp_path / "cache"
    compiled.wait_for_compilations()
    compiled.reset()
