"""Typed JSON configurations: `read_json`, `config_from_json`, `config_to_json`."""

from __future__ import annotations

import dataclasses
import json
import typing

from ..files import json_file as io
from ..files.json_file import dumps
from .errors import UsageError

INF = io.INF  # non-finite floats as strict JSON holds them (dcaljax.files.json_file.strict)


def read_json(path, remedy: str, what: str = "file"):
    """The JSON document of `path`; UsageError naming the file, the problem and `remedy`."""
    try:
        return io.read_json(path, what)
    except ValueError as e:
        raise UsageError(f"{e}; {remedy}") from None


def _is(v, tp) -> bool:
    o, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is typing.Any:
        return True
    if o is typing.Union or (o is not None and type(None) in args):
        return any(_is(v, t) for t in args)
    if tp is type(None):
        return v is None
    if tp is float:
        return io.is_number(v, inf=True)
    if tp is int:
        return isinstance(v, int) and not isinstance(v, bool)
    if o is tuple:
        if not isinstance(v, (list, tuple)):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_is(x, args[0]) for x in v)
        return len(v) == len(args) and all(_is(x, t) for x, t in zip(v, args))
    if o is dict or tp is dict:
        return isinstance(v, dict)
    return isinstance(v, tp)


def _tupled(v, tp=typing.Any):
    """JSON value `v` of type `tp` as the config holds it: lists as tuples, "inf" / "-inf"
    (how `dcaljax.files.json_file.strict` writes them) as floats where a float is expected or the type is
    open (a dict's values)."""
    if isinstance(v, dict):
        return {k: _tupled(x) for k, x in v.items()}
    if isinstance(v, list):
        args = typing.get_args(tp) if typing.get_origin(tp) is tuple else ()
        each = [args[0]] * len(v) if len(args) == 2 and args[1] is Ellipsis else (list(args) or [typing.Any] * len(v))
        return tuple(_tupled(x, t) for x, t in zip(v, each))
    if isinstance(v, str) and v in INF:
        opts = typing.get_args(tp) or (tp,)
        return float(v) if (tp is typing.Any or float in opts) and str not in opts else v
    return v


def config_from_json(cls, doc, source: str):
    """The frozen dataclass `cls` from JSON object `doc`; UsageError naming `source` for a
    missing, unknown or wrongly typed field (lists become tuples). Calls `check()` if any."""
    if not isinstance(doc, dict):
        raise UsageError(f"{source} is not a configuration (a JSON object was expected)")
    hints = typing.get_type_hints(cls)
    fields = [f.name for f in dataclasses.fields(cls)]
    missing, extra = [f for f in fields if f not in doc], [k for k in doc if k not in fields]
    if missing or extra:
        raise UsageError(
            f"{source} does not match this program's configuration"
            + (f"; missing {', '.join(missing)}" if missing else "")
            + (f"; unknown {', '.join(extra)}" if extra else "")
        )
    for k in fields:
        if not _is(doc[k], hints[k]):
            raise UsageError(f"{source}: field {k} has a wrong type or value: {doc[k]!r}")
    cfg = cls(**{k: _tupled(doc[k], hints[k]) for k in fields})
    if hasattr(cfg, "check"):
        try:
            cfg.check()
        except ValueError as e:
            raise UsageError(f"{source}: {e}") from None
    return cfg


def config_to_json(cfg) -> dict:
    """The strict JSON object of a dataclass config (tuples become lists, +-inf "inf" / "-inf")."""
    return json.loads(dumps(dataclasses.asdict(cfg)))
