"""Customized features ``c`` read from the per-slot ``infos`` of a vec env (the targets of customized MAPD, §4).

A customized feature is either an ``infos`` key holding an array per slot (e.g. ``"landmark_distances"``, ``[L]``),
optionally narrowed to some entries (``feature_index``) or to the entry of the slot's own type (``own_type``: the
distance to the agent's own landmark), or a user function ``fn(info_of_slot, agent) -> array``. Reading one step
costs one dict lookup per slot; selection and stacking are vectorised.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

#: A user function computing a slot's customized feature from its ``infos`` entry and its agent index.
FeatureFn = Callable[[Mapping[str, Any], int], Any]


class InfoFeature:
    """Extract one customized feature vector per slot from a step's ``infos``.

    :param source: an ``infos`` key (e.g. ``"landmark_distances"``) or a function ``fn(info, agent) -> array``
    :param feature_index: entries of the key's array to keep (an int or a sequence of ints); ``None`` keeps all.
        Only with a key.
    :param own_type: keep only the entry at the slot's type (``info["agent_type"]`` or the env's ``agent_types``), e.g.
        the distance to the agent's own landmark. Only with a key; exclusive with ``feature_index``.
    :raises ValueError: on an empty key, a non-integer index, or contradictory options
    """

    def __init__(
        self,
        source: str | FeatureFn,
        feature_index: int | Sequence[int] | None = None,
        own_type: bool = False,
    ) -> None:
        if isinstance(source, str):
            if not source:
                raise ValueError("customized='' : expected an infos key such as 'landmark_distances' or a function")
        elif not callable(source):
            raise ValueError(f"customized={source!r}: expected an infos key (str) or a function fn(info, agent) -> array")
        if callable(source) and (feature_index is not None or own_type):
            raise ValueError("feature_index and own_type select entries of an infos key; apply them inside the function")
        if feature_index is not None and own_type:
            raise ValueError(f"feature_index={feature_index!r} and own_type=True both select entries; pass one of them")
        self.source = source
        self.own_type = bool(own_type)
        self.feature_index = None if feature_index is None else _as_index(feature_index)

    @property
    def name(self) -> str:
        """:return: a short label of the feature, e.g. ``"landmark_distances[0]"`` or ``"landmark_distances[own]"``"""
        if not isinstance(self.source, str):
            return getattr(self.source, "__name__", "custom")
        if self.own_type:
            return f"{self.source}[own]"
        if self.feature_index is not None:
            return f"{self.source}[{','.join(str(i) for i in self.feature_index.tolist())}]"
        return self.source

    def read(
        self, infos: Sequence[Mapping[str, Any]], slot_agents: np.ndarray, slot_types: np.ndarray | None = None
    ) -> np.ndarray:
        """Customized feature of every slot after one step.

        :param infos: the vec env's ``infos``, one dict per slot ``[S]``
        :param slot_agents: agent index of each slot ``[S]``
        :param slot_types: type of each slot ``[S]`` (for ``own_type``; read from ``info["agent_type"]`` if ``None``)
        :return: float32 features ``[S, C]``
        :raises ValueError: on a missing key, ragged or non-finite values, or an index out of range
        """
        if callable(self.source):
            fn = self.source
            rows = [np.asarray(fn(info, int(agent)), dtype=np.float32).reshape(-1) for info, agent in zip(infos, slot_agents)]
            return _stack(rows, getattr(self.source, "__name__", "customized function"))
        key = self.source
        try:
            rows = [info[key] for info in infos]
        except KeyError:
            missing = next(slot for slot, info in enumerate(infos) if key not in info)
            raise ValueError(
                f"customized={key!r} is not in the infos of slot {missing} (keys: {sorted(infos[missing])})"
            ) from None
        values = _stack([np.asarray(row, dtype=np.float32).reshape(-1) for row in rows], key)  # [S, L]
        if self.own_type:
            types = slot_types if slot_types is not None else _types_from_infos(infos)  # [S]
            _check_range(types, values.shape[1], key, "agent type")
            return values[np.arange(values.shape[0]), types][:, None]  # [S, 1]
        if self.feature_index is not None:
            _check_range(self.feature_index, values.shape[1], key, "feature_index")
            return values[:, self.feature_index]  # [S, C]
        return values


def _as_index(feature_index: int | Sequence[int]) -> np.ndarray:
    index = np.atleast_1d(np.asarray(feature_index))
    if index.ndim != 1 or index.size == 0 or not np.issubdtype(index.dtype, np.integer) or (index < 0).any():
        raise ValueError(f"feature_index={feature_index!r}: expected a non-negative int or a non-empty sequence of them")
    return index.astype(np.int64)


def _stack(rows: list[np.ndarray], name: str) -> np.ndarray:
    sizes = {row.shape[0] for row in rows}
    if len(sizes) != 1 or 0 in sizes:
        raise ValueError(f"customized feature {name!r} has sizes {sorted(sizes)} across slots: expected one non-zero size")
    values = np.stack(rows)  # [S, C]
    if not np.isfinite(values).all():
        raise ValueError(f"customized feature {name!r} contains NaN or infinite values")
    return values


def _types_from_infos(infos: Sequence[Mapping[str, Any]]) -> np.ndarray:
    try:
        return np.asarray([info["agent_type"] for info in infos], dtype=np.int64)  # [S]
    except KeyError:
        raise ValueError(
            "own_type needs each slot's type: the env exposes neither agent_types nor infos['agent_type']"
        ) from None


def _check_range(index: np.ndarray, size: int, key: str, what: str) -> None:
    if index.size and (index.min() < 0 or index.max() >= size):
        raise ValueError(f"{what} {sorted(set(index.tolist()))} out of range for infos[{key!r}] of size {size}")
