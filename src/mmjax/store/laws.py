"""The laws a results file names, described in it, so that reading the file needs no law code.

`write_header` stores the `mmjax.core.law.LawInfo` of every controller and observer the run's config names
(the configured pair, the ``[[mc.variants]]``' and ``mc.observers``) as the JSON attribute ``laws``:
``{"controllers": {name: info}, "observers": {name: info}}``. `read_laws` gives them back as `FileLaws`,
which the reports ask for a config's pair (`FileLaws.of`): the file's description first (a registered law
of that name lends it its margin function, code), then the registry (files written before descriptions
were stored), then what the config itself says (its table's keys as parameters, without units or docs).
"""

from __future__ import annotations

import dataclasses
import json

from mmjax.config import ConfigError
from mmjax.core.law import CONTROLLERS, OBSERVERS, LawInfo, ParamInfo, describe
from mmjax.domain.params import REAL

LAWS_ATTR = "laws"


def named_laws(cfg) -> tuple[list[str], list[str]]:
    """(controller names, observer names) a `Config` names, each once, in order of appearance."""
    variants = cfg.mc.variants or ()
    controllers = [cfg.controller.name, *(v.controller.name for v in variants)]
    observers = [cfg.observer.name, *(v.observer.name for v in variants), *(cfg.mc.observers or ())]
    return list(dict.fromkeys(controllers)), list(dict.fromkeys(observers))


def unregistered(cfg) -> list[str]:
    """The laws a `Config` names that are not registered in this process, as "controller 'x'" texts."""
    controllers, observers = named_laws(cfg)
    return [f"controller {n!r}" for n in controllers if n not in CONTROLLERS] + [
        f"observer {n!r}" for n in observers if n not in OBSERVERS
    ]


def registered(cfg) -> bool:
    """Whether every law a `Config` names is registered in this process."""
    return not unregistered(cfg)


def require_registered(cfg, path, what: str) -> None:
    """`ConfigError` naming the laws of the file at `path` that are not registered here, before `what`
    (e.g. "replaying a sample") runs their code."""
    missing = unregistered(cfg)
    if missing:
        raise ConfigError(
            f"{path}: {' and '.join(missing)} of this file {'is' if len(missing) == 1 else 'are'} not "
            f"registered here; {what} needs the law's code: pass --plugin MODULE (or a file, "
            "--plugin ./my_law.py), the module that registers it"
        )


def laws_json(cfg, known: FileLaws | None = None) -> str:
    """The ``laws`` attribute of a results file of `cfg` (a `Config`): the laws it names as registered, or
    as `known` describes them (the file a derived one is made from: a merge, a sensitivity of an mc.h5)."""
    known = known or FileLaws()
    controllers, observers = named_laws(cfg)

    def pick(names, registry, stored):
        return {
            n: (describe(registry[n]) if n in registry else stored[n]).to_dict()
            for n in names
            if n in registry or n in stored
        }

    return json.dumps(
        {
            "controllers": pick(controllers, CONTROLLERS, known.controllers),
            "observers": pick(observers, OBSERVERS, known.observers),
        },
        sort_keys=True,
    )


@dataclasses.dataclass(frozen=True)
class FileLaws:
    """The laws described in a results file (empty for a file of before 0.3, or no file: the registry)."""

    controllers: dict = dataclasses.field(default_factory=dict)  # name -> LawInfo
    observers: dict = dataclasses.field(default_factory=dict)

    def controller(self, name: str, values=None) -> LawInfo:
        """The controller called `name`; values: its config table (the last resort)."""
        return _find(self.controllers, CONTROLLERS, "controller", name, values)

    def observer(self, name: str, values=None) -> LawInfo:
        return _find(self.observers, OBSERVERS, "observer", name, values)

    def of(self, cfg) -> tuple[LawInfo, LawInfo]:
        """(controller, observer) of a `Config` or of one of its ``[[mc.variants]]``."""
        return (
            self.controller(cfg.controller.name, cfg.controller.values),
            self.observer(cfg.observer.name, cfg.observer.values),
        )


def read_laws(attrs) -> FileLaws:
    """The `FileLaws` of a results file's attributes."""
    if LAWS_ATTR not in attrs:
        return FileLaws()
    d = json.loads(attrs[LAWS_ATTR])
    return FileLaws(
        {k: LawInfo.from_dict(v) for k, v in d["controllers"].items()},
        {k: LawInfo.from_dict(v) for k, v in d["observers"].items()},
    )


def _find(stored: dict, registry: dict, kind: str, name: str, values) -> LawInfo:
    if name in stored:
        info = stored[name]
        law = registry.get(name)
        return dataclasses.replace(info, margin=law.margin) if kind == "controller" and law is not None else info
    if name in registry:
        return describe(registry[name])
    values = values or {}
    params = tuple(
        ParamInfo(k, "", REAL, isinstance(v, (list, tuple)), True, "", False, (), None)
        for k, v in values.items()
        if not isinstance(v, str)
    )
    return LawInfo(kind, name, "", params, tuple(k for k, v in values.items() if isinstance(v, str)))
