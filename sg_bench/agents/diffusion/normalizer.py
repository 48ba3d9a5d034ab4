"""Per-dimension min-max normalisation to [-1, 1], kept in the module's state dict (Diffusion Policy's scheme).

A key without statistics is an error, never an identity transform. Dimensions whose range is below `eps`
(constant in the data) map to 0 (centred on their value, unit scale). A key's optional ``keep`` mask hides
dimensions from the agent: those normalise to 0 whatever their value (an agent's ``obs.proprio_drop``). A key's
optional ``symlog`` scale ``s`` passes every dimension through ``sign(x) * ln(1 + |x| / s)`` before the min-max
(DreamerV3's symlog, with a scale), so values near 0 keep their resolution beside a wide range (an agent's
``obs.state_symlog``); the min/max stay in data units.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


class Normalizer(nn.Module):
    """Args:
        stats: ``{key: {"min": (D,), "max": (D,)}}``, optionally ``"keep"`` (D,) bool and ``"symlog"`` (a
            positive scale, in the data's units); arrays may have more
            trailing dims (normalised per element of the trailing shape, e.g. centroids (3,) shared by every node).
    """

    def __init__(self, stats: dict[str, dict[str, np.ndarray]], eps: float = 1e-4):
        super().__init__()
        self.keys = tuple(sorted(stats))
        self.eps = eps
        for key in self.keys:
            lo = torch.as_tensor(np.asarray(stats[key]["min"]), dtype=torch.float32)
            hi = torch.as_tensor(np.asarray(stats[key]["max"]), dtype=torch.float32)
            if lo.shape != hi.shape:
                raise ValueError(f"normaliser stats for {key!r}: min {tuple(lo.shape)} and max {tuple(hi.shape)} "
                                 "differ")
            self.register_buffer(self._name(key, "min"), lo)
            self.register_buffer(self._name(key, "max"), hi)
            if "keep" in stats[key]:
                keep = torch.as_tensor(np.asarray(stats[key]["keep"], dtype=bool))
                if keep.shape != lo.shape:
                    raise ValueError(f"normaliser keep mask for {key!r} has shape {tuple(keep.shape)}, its min "
                                     f"{tuple(lo.shape)}")
                self.register_buffer(self._name(key, "keep"), keep)
            if "symlog" in stats[key]:
                scale = float(np.asarray(stats[key]["symlog"]))
                if not np.isfinite(scale) or scale <= 0:
                    raise ValueError(f"normaliser symlog scale for {key!r} is {scale}; give a positive scale")
                self.register_buffer(self._name(key, "symlog"), torch.tensor(scale, dtype=torch.float32))

    @staticmethod
    def _name(key: str, what: str) -> str:
        return f"{key.replace('.', '_')}__{what}"

    def _params(self, key: str) -> tuple[torch.Tensor, torch.Tensor]:
        if key not in self.keys:
            raise KeyError(f"no normalisation statistics for {key!r} (have {list(self.keys)}); compute them from the "
                           "training data (`sg_bench.agents.dataset.TrainingData.stats`) and build the agent with them")
        lo, hi = getattr(self, self._name(key, "min")), getattr(self, self._name(key, "max"))
        lo, hi = self._symlog(key, lo), self._symlog(key, hi)
        span = hi - lo
        const = span < self.eps
        scale = torch.where(const, torch.ones_like(span), 2.0 / span.clamp_min(self.eps))
        offset = torch.where(const, -lo, -lo * scale - 1.0)
        return scale, offset

    def _symlog(self, key: str, x: torch.Tensor) -> torch.Tensor:
        s = getattr(self, self._name(key, "symlog"), None)
        return x if s is None else torch.sign(x) * torch.log1p(x.abs() / s)

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        """x (..., *D) in data units -> (..., *D) in [-1, 1] over the training data."""
        scale, offset = self._params(key)
        x = self._symlog(key, x)
        keep = getattr(self, self._name(key, "keep"), None)
        if keep is not None:
            return torch.where(keep, x * scale + offset, torch.zeros((), dtype=x.dtype))
        return x * scale + offset

    def unnormalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        if hasattr(self, self._name(key, "keep")):
            raise ValueError(f"{key!r} hides dimensions from the agent (a keep mask): it cannot be unnormalised")
        if hasattr(self, self._name(key, "symlog")):
            raise ValueError(f"{key!r} is normalised through a symlog: only observation keys take one, and they "
                             "are never unnormalised")
        scale, offset = self._params(key)
        return (x - offset) / scale

    def stats(self) -> dict[str, dict[str, np.ndarray]]:
        """The min/max (and keep masks, symlog scales) this normaliser was built from (for checkpoints)."""
        out = {}
        for k in self.keys:
            out[k] = {what: getattr(self, self._name(k, what)).numpy().copy()
                      for what in ("min", "max", "keep", "symlog") if hasattr(self, self._name(k, what))}
        return out
