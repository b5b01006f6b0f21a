"""Errors that are shown to users as one clear message, without a traceback."""

from __future__ import annotations

from collections.abc import Iterable


class MyoDexError(Exception):
  """An error caused by bad input or a missing resource, with a message meant for the user."""


def listing(accepted: Iterable[str], limit: int = 12) -> str:
  """`accepted` sorted and comma-separated, the first `limit` of them and how many there are in all."""
  accepted = sorted(accepted)
  shown = ", ".join(accepted[:limit])
  if len(accepted) > limit:
    shown += f", ... ({len(accepted)} in all)"
  return shown


def unknown_value(kind: str, value: object, accepted: Iterable[str], limit: int = 12) -> MyoDexError:
  """Builds the error for a value that is not one of `accepted`, listing what would be."""
  return MyoDexError(f"unknown {kind} {value!r}; accepted: {listing(accepted, limit)}")
