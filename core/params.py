"""Base class of every plugin's params model, and the shared validated field types.

A plugin declares ``class Params(PluginParams): kind: Literal["my_name"] = "my_name"``;
the registry checks that the literal equals the registered name, and the config schema
builds a discriminated union over all registered params models on ``kind``.

Every config section and plugin params model (:class:`StrictModel`) refuses NaN and
infinity in any float field, and configs are validated in pydantic's strict mode
(``core.config.validate_dict``): no string-to-number, number-to-string or bool-to-int
coercion; an int is still accepted where a float is meant, and a TOML array where a
tuple is. The annotated types below give ranges, bounds and per-joint vectors one
definition (and one error message) wherever they appear.
"""

from __future__ import annotations

import typing
from typing import Annotated, Any, Optional

from pydantic import AfterValidator, BaseModel, ConfigDict, model_validator

#: arm joints of the Panda (and of every per-joint vector in a config)
N_JOINTS = 7


def _is_tuple_type(tp) -> bool:
    if typing.get_origin(tp) is tuple or tp is tuple:
        return True
    if typing.get_origin(tp) is Annotated:
        return _is_tuple_type(typing.get_args(tp)[0])
    if typing.get_origin(tp) in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return any(_is_tuple_type(a) for a in typing.get_args(tp) if a is not type(None))
    return False


class StrictModel(BaseModel):
    """Frozen, unknown keys refused, NaN/inf refused; a list given for a tuple field is
    taken as that tuple (TOML and JSON have arrays only), so strict validation works."""

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _arrays_as_tuples(cls, data: Any) -> Any:
        if isinstance(data, dict):
            fields = cls.model_fields
            for k, v in list(data.items()):
                f = fields.get(k) if isinstance(k, str) else None
                if f is not None and isinstance(v, list) and _is_tuple_type(f.annotation):
                    data = {**data, k: tuple(v)}
        return data


class PluginParams(StrictModel):
    """Frozen, strict params of one plugin instance (unknown keys are errors)."""

    kind: str


# -- shared field types ---------------------------------------------------------------------


def _range_check(lo_min: Optional[float] = None, *, lo_exclusive: bool = False, hi_max: Optional[float] = None,
                 strictly_ordered: bool = False, what: str = "range"):
    def check(r: tuple[float, float]) -> tuple[float, float]:
        lo, hi = r
        if strictly_ordered and not lo < hi:
            raise ValueError(f"{what} (low, high): low {lo} must be below high {hi}")
        if not lo <= hi:
            raise ValueError(f"{what} (low, high): low {lo} must be <= high {hi}")
        if lo_min is not None and (lo <= lo_min if lo_exclusive else lo < lo_min):
            raise ValueError(f"{what} (low, high): low {lo} must be {'>' if lo_exclusive else '>='} {lo_min}")
        if hi_max is not None and hi > hi_max:
            raise ValueError(f"{what} (low, high): high {hi} must be <= {hi_max}")
        return r

    return AfterValidator(check)


#: (low, high) with low <= high: the range of a uniform draw
OrderedRange = Annotated[tuple[float, float], _range_check()]
#: (low, high) with low < high: the bounds of a box (a workspace)
Bounds = Annotated[tuple[float, float], _range_check(strictly_ordered=True, what="bounds")]
#: (low, high) of a multiplicative scale: 0 < low <= high
ScaleRange = Annotated[tuple[float, float], _range_check(0.0, lo_exclusive=True, what="scale range")]
#: (low, high) of a factor that may reach 0 (contrast, saturation): 0 <= low <= high
FactorRange = Annotated[tuple[float, float], _range_check(0.0, what="factor range")]
#: (low, high) within [0, 1] (a colour channel, a grey level)
UnitRange = Annotated[tuple[float, float], _range_check(0.0, hi_max=1.0, what="range")]


def _joint_vector(v: tuple[float, ...]) -> tuple[float, ...]:
    if len(v) != N_JOINTS:
        raise ValueError(f"needs {N_JOINTS} values, one per arm joint (got {len(v)})")
    if any(x < 0 for x in v):
        raise ValueError("values must be >= 0 (a gain or limit per joint)")
    return v


#: one value >= 0 per arm joint (gains, limits)
JointVector = Annotated[tuple[float, ...], AfterValidator(_joint_vector)]
