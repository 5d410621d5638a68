"""The backend's settings: when to compile, with which compiler and flags, and where the disk
cache is, as one frozen `BackendSettings`.

The environment supplies the defaults (read when `settings()` is asked, so a variable set
before a call takes effect); `configure` overrides them for this process. Every part of
the backend reads its settings through `settings()`:

======================  =========================  ===========================================
field                   environment variable       default
======================  =========================  ===========================================
``compile``             ``CTR_CASADI_COMPILE``     ``auto``
``compile_after``       ``CTR_CASADI_COMPILE_AFTER``  ``0.3`` (s on the VM)
``cc``                  ``CTR_CASADI_CC``, ``CC``  ``gcc`` or ``cc`` on the PATH
``cflags``              ``CTR_CASADI_CFLAGS``      ``-O3``
``nlp_cflags``          ``CTR_CASADI_NLP_CFLAGS``  ``-O3`` below `NLP_O3_BYTES` of C, else ``-O1``
``cache``               ``CTR_CASADI_CACHE``       ``$XDG_CACHE_HOME/ctr_casadi`` or
                                                   ``~/.cache/ctr_casadi``; ``off``: none
``cache_mb``            ``CTR_CASADI_CACHE_MB``    ``1000``
======================  =========================  ===========================================
"""

from __future__ import annotations

import math
import os
import shlex
import shutil
import sys
from dataclasses import dataclass, fields, replace
from pathlib import Path

from ..description.checks import real
from ..description.errors import InputError

#: Values of ``compile``.
COMPILE_MODES = ("auto", "always", "never")
_ALIASES = {"1": "always", "yes": "always", "true": "always", "0": "never", "no": "never",
            "false": "never", "off": "never", "": "auto"}
#: Cache names of compiled IPOPT problems (`nlp`) begin with this (families: "ctr_" + hash).
NLP_PREFIX = "ctr_nlp_"
#: Generated C of an IPOPT problem below this size compiles with -O3, above it with -O1.
NLP_O3_BYTES = 2_000_000


@dataclass(frozen=True)
class BackendSettings:
    """How the backend evaluates, compiles and caches (module docstring: the defaults)."""

    compile: str = "auto"
    """'auto': compile a family or IPOPT problem in the background once it has run
    ``compile_after`` seconds on the CasADi VM; 'always': compile at once and wait;
    'never': the VM only."""
    compile_after: float = 0.3
    """Seconds on the VM after which 'auto' starts compiling."""
    cc: str | None = None
    """Path of the C compiler; None: no compiler (everything runs on the VM)."""
    cflags: tuple[str, ...] = ("-O3",)
    """Flags of the families' compilations."""
    nlp_cflags: tuple[str, ...] | None = None
    """Flags of the IPOPT problems' compilations; None: by the size of their C (`cflags`)."""
    cache: Path | None = None
    """The disk cache's directory; None: no disk cache (nothing read or written)."""
    cache_mb: float = 1000.0
    """Megabytes the disk cache may hold; beyond it the least recently used go first."""

    def __post_init__(self):
        if self.cc is not None and not isinstance(self.cc, str):
            raise InputError("cc", f"must be the compiler's path (text) or None, got {self.cc!r}")
        for name in ("cflags", "nlp_cflags"):
            value = getattr(self, name)
            if value is None and name == "nlp_cflags":
                continue
            if not isinstance(value, tuple) or not all(isinstance(f, str) for f in value):
                raise InputError(name, f"must be a tuple of flags, e.g. ('-O3',), got {value!r}")
        if self.cache is not None and not isinstance(self.cache, Path):
            if not isinstance(self.cache, str):
                raise InputError("cache", f"must be a directory (a path) or None, got "
                                          f"{self.cache!r}")
            object.__setattr__(self, "cache", Path(self.cache).expanduser())
        if self.compile not in COMPILE_MODES:
            raise InputError("compile", f"unknown mode {self.compile!r}; allowed: "
                                        f"{', '.join(COMPILE_MODES)}")
        for name in ("compile_after", "cache_mb"):
            object.__setattr__(self, name, real(getattr(self, name), name, 0))

    @classmethod
    def from_environment(cls, env=None) -> BackendSettings:
        """The settings the environment ``env`` (default `os.environ`) asks for."""
        env = os.environ if env is None else env
        cc_name = env.get("CTR_CASADI_CC") or env.get("CC")
        cc = shutil.which(cc_name) if cc_name else (shutil.which("gcc") or shutil.which("cc"))
        cache_env = env.get("CTR_CASADI_CACHE")
        if cache_env and cache_env.strip().lower() in ("off", "none", "0"):
            cache = None
        elif cache_env:
            cache = Path(cache_env).expanduser()
        else:
            cache = _default_cache(env)
        nlp = env.get("CTR_CASADI_NLP_CFLAGS")
        return cls(compile=_mode(env.get("CTR_CASADI_COMPILE", "auto")),
                   compile_after=_number(env, "CTR_CASADI_COMPILE_AFTER", 0.3),
                   cc=cc, cflags=_flags(env, "CTR_CASADI_CFLAGS", "-O3"),
                   nlp_cflags=None if nlp is None else _flags(env, "CTR_CASADI_NLP_CFLAGS"),
                   cache=cache, cache_mb=_number(env, "CTR_CASADI_CACHE_MB", 1000.0))


def _default_cache(env) -> Path:
    """Where the disk cache is unless ``CTR_CASADI_CACHE`` says otherwise."""
    return Path(env.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ctr_casadi"


def _mode(text: str) -> str:
    """A ``CTR_CASADI_COMPILE`` value as a mode; an unknown one is an error naming it."""
    mode = text.strip().lower()
    mode = _ALIASES.get(mode, mode)
    if mode not in COMPILE_MODES:
        raise InputError("CTR_CASADI_COMPILE", f"unknown mode {text!r}; allowed: "
                                               f"{', '.join(COMPILE_MODES)} (or unset it)")
    return mode


def _number(env, name: str, default: float) -> float:
    """``env[name]`` as a number >= 0 (``default`` when unset); an error naming the
    variable otherwise."""
    text = env.get(name)
    if text is None:
        return default
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if math.isfinite(value) and value >= 0:
        return value
    raise InputError(name, f"must be a finite number >= 0, got {text!r} (or unset it)")


def _flags(env, name: str, default: str = "") -> tuple[str, ...]:
    """``env[name]`` split as a shell would; an error naming the variable otherwise."""
    try:
        return tuple(shlex.split(env.get(name, default)))
    except ValueError as exc:
        raise InputError(name, f"cannot split {env.get(name)!r} into compiler flags: "
                               f"{exc} (or unset it)") from None


_OVERRIDES: dict = {}
#: The variables `BackendSettings.from_environment` reads (PATH and HOME: where the
#: compiler and the default cache are).
ENVIRONMENT = ("CTR_CASADI_CC", "CC", "PATH", "CTR_CASADI_CACHE", "XDG_CACHE_HOME", "HOME",
               "CTR_CASADI_NLP_CFLAGS", "CTR_CASADI_COMPILE", "CTR_CASADI_COMPILE_AFTER",
               "CTR_CASADI_CFLAGS", "CTR_CASADI_CACHE_MB")
_READ: dict = {}  # the environment's settings, by the values of `ENVIRONMENT`


def settings() -> BackendSettings:
    """The settings in force: the environment's (read again whenever one of its variables
    changed: a solve asks for them often, and finding the compiler costs ~0.2 ms), with
    what `configure` set on top."""
    values = tuple(os.environ.get(name) for name in ENVIRONMENT)
    base = _READ.get(values)
    if base is None:
        _READ.clear()
        base = _READ[values] = BackendSettings.from_environment()
    return replace(base, **_OVERRIDES) if _OVERRIDES else base


def configure(**changes) -> BackendSettings:
    """Override fields of the settings for this process (``configure()`` with no arguments
    goes back to the environment's); returns the settings then in force."""
    names = {f.name for f in fields(BackendSettings)}
    unknown = sorted(set(changes) - names)
    if unknown:
        raise InputError(unknown[0], f"not a backend setting; allowed: {', '.join(sorted(names))}")
    replace(BackendSettings.from_environment(), **changes)  # validates the values
    if not changes:
        _OVERRIDES.clear()
    _OVERRIDES.update(changes)
    return settings()


# The accessors the backend uses (one field each).

# `mode` and `compile_after` are asked on every VM evaluation: they read their one variable.

def mode() -> str:
    """'auto', 'always' or 'never' (`BackendSettings.compile`)."""
    if "compile" in _OVERRIDES:
        return _OVERRIDES["compile"]
    return _mode(os.environ.get("CTR_CASADI_COMPILE", "auto"))


def compile_after() -> float:
    """`BackendSettings.compile_after`."""
    if "compile_after" in _OVERRIDES:
        return _OVERRIDES["compile_after"]
    return _number(os.environ, "CTR_CASADI_COMPILE_AFTER", 0.3)


def compiler() -> str | None:
    """The C compiler's path, or None (then everything runs on the CasADi VM)."""
    return settings().cc


def cflags(nlp: bool = False, c_bytes: int | None = None) -> list[str]:
    """The C compiler's flags: `BackendSettings.cflags` for the families,
    `BackendSettings.nlp_cflags` for the IPOPT problems (`nlp`). Their default depends on
    the size of the generated C (``c_bytes``; without it, the rule itself, for the library's
    hash): ``-O3`` below `NLP_O3_BYTES`, ``-O1`` above, where -O3 takes many times longer
    (an IK problem: 1.4 MB of C, ~20 s of gcc -O3; a two-target design: 9.7 MB, over ten
    minutes with -O3, under one with -O1)."""
    s = settings()
    if not nlp:
        return list(s.cflags)
    if s.nlp_cflags is not None:
        return list(s.nlp_cflags)
    if c_bytes is None:
        return [f"-O3 below {NLP_O3_BYTES} bytes of C, else -O1"]
    return ["-O3" if c_bytes < NLP_O3_BYTES else "-O1"]


def cache_dir() -> Path:
    """The disk cache's directory (where it would be, when it is off)."""
    s = settings()
    return s.cache if s.cache is not None else _default_cache(os.environ)


def cache_limit() -> int:
    """Bytes the disk cache may hold: beyond it the least recently used families are
    removed."""
    return int(settings().cache_mb * 2 ** 20)


_SAID: set = set()  # the ``once`` keys of `say`


def say(text: str, once=None):
    """One line of the backend's news on stderr; with ``once`` (a key), only the first time
    that key is said in this process."""
    if once is not None:
        if once in _SAID:
            return
        _SAID.add(once)
    print(f"ctr_casadi: {text}", file=sys.stderr, flush=True)
