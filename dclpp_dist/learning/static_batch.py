"""A training batch of fixed layout in one flat device buffer: the static inputs of a CUDA graph.

`copy_(batch)` packs a replay sample's leaves into one host buffer (pinned for CUDA) and moves it
with a single non-blocking transfer, instead of one transfer per key (11 for a SAC batch).
`batch` is a TensorDict whose leaves are views of that buffer; a captured graph reads them.

    static = StaticBatch(first_sample, "cuda")
    static.copy_(rb.sample())       # one H2D copy, no host sync
    out = update(static.batch)      # the same tensors on every call
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

ALIGN_BYTES = 64
"""Offset alignment of each leaf in the flat buffer (a dtype view needs a multiple of its size)."""


class StaticBatch:
    """Leaves of `template` (keys, shapes, dtypes) laid out in one uint8 buffer on `device`."""

    def __init__(self, template: TensorDictBase, device: str | torch.device) -> None:
        self.device = torch.device(device)
        self._layout = []  # (key, shape, dtype, byte offset, bytes)
        offset = 0
        for key in sorted(template.keys(include_nested=True, leaves_only=True), key=str):
            t = template.get(key)
            nbytes = t.numel() * t.element_size()
            self._layout.append((key, tuple(t.shape), t.dtype, offset, nbytes))
            offset += -(-nbytes // ALIGN_BYTES) * ALIGN_BYTES
        self.nbytes = offset
        self.buffer = torch.zeros(self.nbytes, dtype=torch.uint8, device=self.device)
        self._dsts = self._views(self.buffer)
        self.batch = TensorDict(
            dict(zip(self.keys, self._dsts)), batch_size=template.batch_size, device=self.device
        )
        self._pin = self.device.type == "cuda"

    @property
    def keys(self) -> list:
        return [key for key, *_ in self._layout]

    def _views(self, buffer: torch.Tensor) -> list[torch.Tensor]:
        return [
            buffer[offset : offset + nbytes].view(dtype).view(shape)
            for _, shape, dtype, offset, nbytes in self._layout
        ]

    def copy_(self, batch: TensorDictBase) -> TensorDict:
        """Write `batch`'s leaves into the static buffer (one transfer); returns `self.batch`.

        Raises ValueError when a leaf's shape or dtype differs from the template's (a silent
        broadcast or cast would feed the graph wrong data). Keys not in the template are ignored.
        """
        srcs = self._sources(batch)
        if all(s.device == self.device for s in srcs):
            torch._foreach_copy_(self._dsts, srcs)
        else:
            self._copy_staged(srcs)
        return self.batch

    def _sources(self, batch: TensorDictBase) -> list[torch.Tensor]:
        srcs = []
        for key, shape, dtype, _, _ in self._layout:
            src = batch.get(key)
            if tuple(src.shape) != shape or src.dtype != dtype:
                raise ValueError(
                    f"batch {key!r} is {tuple(src.shape)} {src.dtype}, the static "
                    f"batch holds {shape} {dtype}"
                )
            srcs.append(src)
        return srcs

    def _copy_staged(self, srcs: list[torch.Tensor]) -> None:
        # A fresh staging buffer each call: the caching host allocator recycles it only after the
        # transfer that reads it has completed, so no copy in flight is ever overwritten.
        staging = torch.empty(self.nbytes, dtype=torch.uint8, pin_memory=self._pin)
        for dst, src in zip(self._views(staging), srcs):
            dst.copy_(src)
        self.buffer.copy_(staging, non_blocking=self._pin)
