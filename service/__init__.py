"""Zenoh planner service, message codecs, configuration, the cycle function and the CLI.

The public names below are loaded on first use (PEP 562), so ``import service`` and the replay
benchmark's use of :func:`plan_cycle` do not import Zenoh.

Example::

    from service import load_config, run
    import threading

    stop = threading.Event()
    run(load_config("examples/sinav.toml"), stop_event=stop)   # until stop.set()
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, str] = {
    "Task": "service.pipeline",
    "CycleConfig": "service.pipeline",
    "CycleOutput": "service.pipeline",
    "CycleTimings": "service.pipeline",
    "PedestrianGroup": "service.pipeline",
    "plan_cycle": "service.pipeline",
    "predict_crowd": "service.pipeline",
    "pedestrian_groups": "service.pipeline",
    "ServiceConfig": "service.config",
    "ServiceSettings": "service.config",
    "ZenohSettings": "service.config",
    "SecuritySettings": "service.config",
    "RosSettings": "service.config",
    "config_from_mapping": "service.config",
    "load_config": "service.config",
    "ServiceError": "service.errors",
    "TaskError": "service.errors",
    "ConfigError": "service.errors",
    "MessageError": "service.errors",
    "PlannerNode": "service.node",
    "run": "service.node",
    "main": "service.node",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'service' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
