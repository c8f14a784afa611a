"""Plugins from other packages: the one loader of predictors, displays and operator models.

Each kind of plugin is a :class:`Kind`: a registry of named factories (the built-ins are
registered in it the same way a plugin is), the entry-point group an installed distribution
declares its factories in, and the contract its objects must meet. Three kinds exist:

- ``predictor``: entry-point group ``delaycomp.predictors``, registry in
  :mod:`delaycomp.predict.base`;
- ``display``: entry-point group ``delaycomp.displays``, registry in
  :mod:`delaycomp.sim.display`;
- ``operator model``: entry-point group ``delaycomp.operators``, registry in
  :mod:`delaycomp.sim.operators`.

Two ways in, the same for every kind:

- **Entry points**: an installed distribution declares, in its own ``pyproject.toml``::

      [project.entry-points."delaycomp.displays"]
      dead-reckoning = "my_package.display:DeadReckoning"

  The entry point's name is the registered name and its object the factory (it does not
  register itself). :meth:`Kind.load` puts every such name into the kind's registry on the
  kind's first lookup, without importing anything; the object is imported the first time it
  is made, so a broken plugin disturbs only the runs that use it.
- **Modules** (``--plugin my_package.display``): :func:`load_module` imports the module, which
  registers with the kind's decorator (``@register_predictor(NAME)``,
  ``@register_display(NAME)``, ``@register_operator_model(NAME)``) as a built-in does. What it
  registers during its import is its own (a factory defined in ``delaycomp`` itself is a
  built-in, never a plugin's). The module paths are kept in the environment variable
  :data:`PLUGINS_ENV`, so the worker processes a grid starts (fresh interpreters) import them
  too.

Either way the plugin is checked against its kind's contract (``Kind.check``, set by the
kind's module); what fails is a :class:`PluginError`, one line naming the plugin and what is
missing. Every plugin a process uses is written into :func:`delaycomp.provenance.versions`
(``plugin:<distribution>`` and ``plugin:<kind>:<name>``), which every run's JSON carries.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from delaycomp.errors import InputError
from delaycomp.provenance import record_plugin

__all__ = ["PLUGINS_ENV", "PluginError", "PluginInfo", "Kind", "KINDS", "load_module",
           "loaded_modules", "module_names"]

#: Environment variable with the ``--plugin`` module paths (comma-separated) a process and its
#: workers import.
PLUGINS_ENV = "DELAYCOMP_PLUGINS"


class PluginError(InputError):
    """A plugin that cannot be imported or breaks its kind's contract (one line naming it)."""


@dataclass(frozen=True)
class PluginInfo:
    """Where a plugin comes from.

    Attributes
    ----------
    kind : str
        ``predictor``, ``display`` or ``operator model``.
    name : str
        Registered name.
    source : str
        ``entry point NAME = module:object`` or ``module PATH``.
    distribution, version : str or None
        The installed distribution that provides it (None: a module on ``sys.path`` only).
    module : str
        Module holding the factory.
    """

    kind: str
    name: str
    source: str
    distribution: str | None
    version: str | None
    module: str

    def describe(self) -> str:
        """``plugin display 'dead-reckoning' (entry point ... of delaycomp-example 0.1.0)``."""
        of = (f" of {self.distribution} {self.version}" if self.distribution
              else " (no installed distribution)")
        return f"plugin {self.kind} {self.name!r} ({self.source}{of})"

    def record(self) -> None:
        """Write the plugin into :func:`delaycomp.provenance.versions`."""
        record_plugin(self.distribution or self.module, self.version or "not installed",
                      self.kind.replace(" ", "-"), self.name)


#: Every kind, by its noun, in the order their modules were imported.
KINDS: dict[str, Kind] = {}
_LOADING: list[str] = []  # the --plugin modules being imported (innermost last)
_MODULES: dict[str, list[tuple[Kind, str]]] = {}  # module path -> what it registered


class Kind:
    """One kind of plugin: its registry, entry-point group and contract.

    Parameters
    ----------
    noun : str
        What one is called in messages (``"display"``).
    group : str
        Entry-point group of installed plugins.
    contract : str
        The contract, as error lines state it.
    methods : tuple of str
        Methods every object a factory makes must have.
    decorator : str
        How a ``--plugin`` module registers one (``"@register_display(NAME)"``).
    builtin : callable, optional
        Called before every lookup: imports the modules that register the built-ins.

    Attributes
    ----------
    check : callable or None
        ``check(name)``: the full contract check of a plugin (raises :class:`PluginError`);
        set by the kind's module once its function is defined.
    """

    def __init__(self, noun: str, group: str, contract: str, methods: tuple[str, ...],
                 decorator: str, builtin: Callable[[], None] | None = None) -> None:
        self.noun, self.group, self.contract = noun, group, contract
        self.methods, self.decorator, self.builtin = methods, decorator, builtin
        self.factories: dict[str, Callable[..., Any]] = {}
        self.info: dict[str, PluginInfo] = {}
        self.check: Callable[[str], None] | None = None
        self.scanned = False
        KINDS[noun] = self

    def register(self, name: str) -> Callable:
        """Decorator: make the factory available under ``name`` (public, for plugins)."""
        def wrap(factory: Callable) -> Callable:
            self.add(name, factory)
            return factory
        return wrap

    def add(self, name: str, factory: Callable) -> None:
        """Register ``factory`` as ``name``; a second, different factory is a ``ValueError``."""
        taken = self.factories.get(name)
        if taken is not None and taken is not factory:
            raise ValueError(f"{self.noun} name {name!r} is already registered")
        self.factories[name] = factory
        if _LOADING and not getattr(factory, "__module__", "").startswith("delaycomp."):
            _MODULES.setdefault(_LOADING[-1], []).append((self, name))

    def load(self) -> None:
        """The built-ins, then (once per process) every installed entry point of
        :attr:`group` and the modules named in :data:`PLUGINS_ENV`.

        Raises
        ------
        PluginError
            If an entry point's name is taken (a built-in or another plugin), or a module fails.
        """
        if self.builtin is not None:
            self.builtin()
        if self.scanned:
            return
        self.scanned = True
        for ep in metadata.entry_points(group=self.group):
            dist = ep.dist
            info = PluginInfo(self.noun, ep.name, f"entry point {ep.name} = {ep.value}",
                              dist.name if dist else None, dist.version if dist else None,
                              ep.module)
            if self.info.get(ep.name) == info:  # registered by an earlier scan
                continue
            try:
                self.add(ep.name, _EntryPointFactory(ep, info, self))
            except ValueError:
                raise PluginError(f"{info.describe()}: the name {ep.name!r} is taken by a "
                                  f"built-in {self.noun} or another plugin; rename the entry "
                                  "point") from None
            self.info[ep.name] = info
        for path in loaded_modules():
            load_module(path)

    def names(self) -> list[str]:
        """Every registered name (built-ins and plugins), sorted."""
        self.load()
        return sorted(self.factories)

    def get(self, name: str) -> Callable[..., Any] | None:
        """The factory of ``name`` (None: no such name)."""
        self.load()
        return self.factories.get(name)

    def plugin(self, name: str) -> PluginInfo | None:
        """The origin of ``name`` if a plugin provides it, else None."""
        self.load()
        return self.info.get(name)

    def describe(self, name: str) -> str:
        """``name`` as an error line names it: the plugin and its origin, or the built-in."""
        info = self.plugin(name)
        return info.describe() if info else f"{self.noun} {name!r}"

    def check_methods(self, made: Any, name: str) -> None:
        """Refuse an object without one of :attr:`methods` (one line naming the plugin)."""
        missing = [m for m in self.methods if not callable(getattr(made, m, None))]
        if missing:
            what = self.describe(name)
            raise PluginError(f"{what}: the {self.noun} it makes ({type(made).__name__}) has "
                              f"no {' or '.join(m + '()' for m in missing)}; expected "
                              f"{self.contract}")


class _EntryPointFactory:
    """The registered factory of an entry point: imports its object on first use."""

    def __init__(self, entry_point: metadata.EntryPoint, info: PluginInfo, kind: Kind) -> None:
        self.entry_point, self.info, self.kind = entry_point, info, kind
        self._target: Any = None

    def __call__(self, *args: Any, **options: Any) -> Any:
        if self._target is None:
            try:
                target = self.entry_point.load()
            except Exception as err:
                raise PluginError(f"{self.info.describe()}: cannot import it: "
                                  f"{type(err).__name__}: {err}") from None
            if not callable(target):
                raise PluginError(f"{self.info.describe()}: {self.entry_point.value} is a "
                                  f"{type(target).__name__}, not a factory; expected a class "
                                  f"or function making a {self.kind.noun}: "
                                  f"{self.kind.contract}")
            self._target = target
            self.info.record()
        try:
            made = self._target(*args, **options)
        except Exception as err:
            raise PluginError(f"{self.info.describe()}: cannot be made: "
                              f"{type(err).__name__}: {err}; expected {self.kind.contract}"
                              ) from None
        self.kind.check_methods(made, self.info.name)
        return made


def loaded_modules() -> list[str]:
    """The ``--plugin`` module paths this process has loaded (or inherited in
    :data:`PLUGINS_ENV`), in order: what a worker that does not share the environment, such
    as a Dask worker, must :func:`load_module` before it runs this process's tasks."""
    return [m for m in os.environ.get(PLUGINS_ENV, "").split(",") if m]


def module_names(path: str) -> list[str]:
    """The names module ``path`` registered (after :func:`load_module`), in order."""
    return [name for _, name in _MODULES.get(path, [])]


def load_module(path: str) -> list[str]:
    """Import plugin module ``path`` (``--plugin``) and check what it registers, of any kind.

    Returns the names it registered; the path joins :data:`PLUGINS_ENV` so that worker
    processes import it too. A second call returns the same names.

    Raises
    ------
    PluginError
        If the module cannot be imported, registers nothing, or something it registers breaks
        its kind's contract (``Kind.check``).
    """
    if path in _MODULES:  # loaded, or being loaded (a kind's first lookup just below)
        return module_names(path)
    found = _MODULES[path] = []
    try:
        for kind in list(KINDS.values()):  # built-ins and entry points are in before it
            kind.load()
        _import_registering(path)
    except BaseException:
        del _MODULES[path]
        raise
    if not found:
        del _MODULES[path]
        kinds = sorted(KINDS.values(), key=lambda k: (k.noun != "predictor", k.noun))
        raise PluginError(f"--plugin {path}: the module registers no "
                          f"{_either([k.noun for k in kinds])}; expected "
                          f"{_either([k.decorator for k in kinds])} on a class or function of it")
    dist, version = _distribution_of(path)
    for kind, name in found:
        kind.info[name] = PluginInfo(kind.noun, name, f"module {path}", dist, version, path)
    for kind, name in found:
        if kind.check is not None:
            kind.check(name)
        kind.info[name].record()
    if path not in loaded_modules():
        os.environ[PLUGINS_ENV] = ",".join([*loaded_modules(), path])
    return module_names(path)


def _import_registering(path: str) -> None:
    """Import ``path``; what it registers meanwhile is its own (:meth:`Kind.add`)."""
    _LOADING.append(path)
    try:
        importlib.import_module(path)
    except Exception as err:
        raise PluginError(f"--plugin {path}: cannot import it: {type(err).__name__}: {err}"
                          ) from None
    finally:
        _LOADING.pop()


def _either(words: list[str]) -> str:
    """``a``, ``a or b``, ``a, b or c``."""
    return " or ".join(filter(None, [", ".join(words[:-1]), words[-1]]))


def _distribution_of(module: str) -> tuple[str | None, str | None]:
    """The installed distribution that provides ``module``'s top-level package."""
    dists = metadata.packages_distributions().get(module.split(".")[0], [])
    if not dists:
        return None, None
    return dists[0], metadata.version(dists[0])
