"""Survey instruments, defined in config (``experiments/instruments/*.toml``), so that a new
questionnaire (Likert with N points, semantic differential, reverse-scored items, subscales)
needs no code.

A response is a mapping item id -> integer rating in ``1..points``; it must answer every item
and nothing else. Scores: the raw answers, each item's scored value (``points + 1 - rating`` for
reverse-scored items), and the mean scored value of each subscale.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from control.errors import ConfigError
from server.protocol.bundled import bundled_toml


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Item(_Strict):
    id: Annotated[str, Field(pattern=r"^[a-z][a-z0-9_]{0,63}$")]
    text: str | None = None
    label: str | None = None
    left: str | None = None
    right: str | None = None
    reverse: bool = False
    subscales: tuple[str, ...] = ()


class Instrument(_Strict):
    key: str
    title: str
    kind: Literal["likert", "semantic_differential"]
    points: Annotated[int, Field(ge=2, le=11)]
    anchors: tuple[str, ...] = ()
    items: Annotated[tuple[Item, ...], Field(min_length=1)]

    @model_validator(mode="after")
    def _consistent(self) -> Instrument:
        ids = [i.id for i in self.items]
        if len(ids) != len(set(ids)):
            raise ValueError("items: ids must be unique")
        if self.anchors and len(self.anchors) != self.points:
            raise ValueError(f"anchors: {len(self.anchors)} anchors for a {self.points}-point scale")
        for item in self.items:
            if self.kind == "likert" and not item.text:
                raise ValueError(f"items.{item.id}: a Likert item needs text")
            if self.kind == "semantic_differential" and not (item.left and item.right):
                raise ValueError(f"items.{item.id}: a semantic-differential item needs left and right")
        return self

    @property
    def subscales(self) -> list[str]:
        return sorted({s for item in self.items for s in item.subscales})

    def validate_answers(self, answers: dict[str, Any]) -> dict[str, int]:
        """The answers as ints, or :class:`ValueError` naming every problem."""
        problems: list[str] = []
        ids = {i.id for i in self.items}
        unknown = sorted(set(answers) - ids)
        if unknown:
            problems.append(f"unknown items: {', '.join(unknown)}")
        missing = [i.id for i in self.items if i.id not in answers]
        if missing:
            problems.append(f"unanswered items: {', '.join(missing)}")
        clean: dict[str, int] = {}
        for item in self.items:
            if item.id not in answers:
                continue
            value = answers[item.id]
            if isinstance(value, bool) or not isinstance(value, int):
                problems.append(f"{item.id}: must be an integer from 1 to {self.points}, got {value!r}")
            elif not 1 <= value <= self.points:
                problems.append(f"{item.id}: {value} is outside 1..{self.points}")
            else:
                clean[item.id] = value
        if problems:
            raise ValueError("; ".join(problems))
        return clean

    def score(self, answers: dict[str, int]) -> dict[str, Any]:
        scored = {i.id: (self.points + 1 - answers[i.id]) if i.reverse else answers[i.id] for i in self.items}
        subscales = {}
        for name in self.subscales:
            values = [scored[i.id] for i in self.items if name in i.subscales]
            subscales[name] = sum(values) / len(values)
        return {"scored": scored, "subscales": subscales}

    def public(self) -> dict[str, Any]:
        """What the participant's form needs (no scoring keys)."""
        return {
            "key": self.key,
            "title": self.title,
            "kind": self.kind,
            "points": self.points,
            "anchors": list(self.anchors),
            "items": [
                {k: v for k, v in i.model_dump(include={"id", "text", "left", "right"}).items() if v is not None}
                for i in self.items
            ],
        }


def parse_instrument(data: dict[str, Any], name: str = "instrument") -> Instrument:
    try:
        return Instrument.model_validate(data)
    except ValidationError as exc:
        parts = [
            f"{'.'.join(str(p) for p in e.get('loc', ())) or 'instrument'}: "
            f"{e.get('msg', '').removeprefix('Value error, ')}"
            for e in exc.errors()
        ]
        raise ConfigError(f"instrument {name}: " + "; ".join(parts)) from None


@lru_cache(maxsize=32)
def bundled_instrument(key: str) -> Instrument:
    """An instrument shipped in ``experiments/instruments``."""
    instrument = parse_instrument(bundled_toml("instruments", key, "survey instrument"), key)
    if instrument.key != key:
        raise ConfigError(f"instrument file {key}.toml declares key {instrument.key!r}")
    return instrument
