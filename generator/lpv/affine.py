"""Matrices affine in the scheduling variables: M(rho) = M0 + sum_i rho_i M_i."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Affine:
    """terms[0] is M0, terms[i] multiplies rho_{i-1}."""

    terms: tuple[np.ndarray, ...]

    def __post_init__(self):
        object.__setattr__(self, "_stack", np.array(self.terms, dtype=float))

    @classmethod
    def constant(cls, M, n_rho: int) -> "Affine":
        M = np.atleast_2d(np.asarray(M, dtype=float))
        return cls((M,) + tuple(np.zeros_like(M) for _ in range(n_rho)))

    @property
    def shape(self) -> tuple[int, int]:
        return self.terms[0].shape

    @property
    def n_rho(self) -> int:
        return len(self.terms) - 1

    @property
    def is_constant(self) -> bool:
        return all(not np.any(T) for T in self.terms[1:])

    def __call__(self, rho) -> np.ndarray:
        st = self._stack
        out = st[0].copy()
        for r, T in zip(np.asarray(rho, dtype=float).reshape(-1), st[1:]):
            out += r * T
        return out

    def to_json(self) -> list:
        return [T.tolist() for T in self.terms]

    @classmethod
    def from_json(cls, data) -> "Affine":
        return cls(tuple(np.array(T, dtype=float).reshape(len(T), -1) if len(T) else np.zeros((0, 0))
                         for T in data))
