"""Door specs between the API (dicts) and the pipeline (DoorSpec), validated by the contract's parser."""

from __future__ import annotations

from pipeline.io.door_spec import DoorSpec, door_spec_to_dict, parse_door_spec

from app.core.errors import invalid
from app.schemas import DoorSpecModel


def canonical_spec(model: DoorSpecModel | dict) -> dict:
    """Validate with parse_door_spec; returns the canonical dict. 422 naming ``spec.<field>`` on bad input."""
    data = model.model_dump(exclude_none=True) if isinstance(model, DoorSpecModel) else model
    try:
        return door_spec_to_dict(parse_door_spec(data))
    except ValueError as exc:
        raise invalid(str(exc), prefix="spec") from None


def spec_of(row_spec: dict) -> DoorSpec:
    return parse_door_spec(row_spec)
