"""The recurrent policy: ResNet encoder + GRU, modelled on EPOM (REFERENCE.md section 3).

The original EPOM network has about 9.7 M parameters, almost all of them in the Linear
that flattens a 64x15x15 feature map. This project runs the policy for every agent at
every step on CPU, so the default here (the shipped size, 867,918 parameters, no residual
block) is ~11x smaller; models/README.md has the measured size/latency trade-off behind it
(on one core the 3x3 convolutions dominate the latency, so depth goes first). The other
change is a 1x1 "reduce" convolution before the flatten (it keeps the spatial layout, which
global pooling would throw away, while shrinking the flatten from C*W*W to R*W*W features).
Every width is a constructor argument so other variants need no code change.

`forward` is one step for a batch of agents and is the graph exported to ONNX; the Rust
side owns the hidden state (it zeroes an agent's row when its episode starts).
`forward_sequence` runs the same weights over [B, T] sequences for training.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from .inputs import NUM_SCALARS, OBS_CHANNELS

NUM_ACTIONS = 5


@dataclass(frozen=True)
class PolicyConfig:
    """Architecture hyper-parameters; stored in checkpoints and in the ONNX metadata."""

    window: int = 15
    channels: int = 32
    blocks: int = 0
    reduce: int = 8
    scalar_hidden: int = 32
    hidden: int = 256

    def to_dict(self) -> dict:
        return asdict(self)


class ResidualBlock(nn.Module):
    """Two 3x3 convolutions with an identity skip, as in EPOM's ResNet encoder."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)
        self.act = nn.ReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(x + self.conv2(self.act(self.conv1(x))))


class EpomPolicy(nn.Module):
    """obs [B,3,W,W], scalars [B,4], hidden [B,H] -> logits [B,5], value [B,1], hidden_out [B,H]."""

    def __init__(self, config: PolicyConfig = PolicyConfig()) -> None:
        super().__init__()
        self.config = config
        c = config
        self.stem = nn.Sequential(nn.Conv2d(OBS_CHANNELS, c.channels, 3, padding=1), nn.ReLU())
        self.blocks = nn.Sequential(*[ResidualBlock(c.channels) for _ in range(c.blocks)])
        self.reduce = nn.Sequential(nn.Conv2d(c.channels, c.reduce, 1), nn.ReLU())
        self.scalar_mlp = nn.Sequential(
            nn.Linear(NUM_SCALARS, c.scalar_hidden),
            nn.ReLU(),
            nn.Linear(c.scalar_hidden, c.scalar_hidden),
            nn.ReLU(),
        )
        self.project = nn.Sequential(
            nn.Linear(c.reduce * c.window * c.window + c.scalar_hidden, c.hidden), nn.ReLU()
        )
        # nn.GRU (not a hand-written cell): the dynamo exporter lowers it to one ONNX GRU
        # node, which ONNX Runtime runs correctly; a hand-written cell exported an invalid model.
        self.gru = nn.GRU(c.hidden, c.hidden, batch_first=True)
        self.policy_head = nn.Linear(c.hidden, NUM_ACTIONS)
        self.value_head = nn.Linear(c.hidden, 1)

    def param_count(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def encode(self, obs: torch.Tensor, scalars: torch.Tensor) -> torch.Tensor:
        """Per-step features [B, H] from obs [B,3,W,W] and scalars [B,4] (no recurrence)."""
        x = self.reduce(self.blocks(self.stem(obs)))
        return self.project(torch.cat([x.flatten(1), self.scalar_mlp(scalars)], dim=1))

    def forward(
        self, obs: torch.Tensor, scalars: torch.Tensor, hidden: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step for a batch of agents; this is exactly what is exported to ONNX."""
        features = self.encode(obs, scalars)
        core, hidden_out = self.gru(features.unsqueeze(1), hidden.unsqueeze(0))
        core = core.squeeze(1)
        return self.policy_head(core), self.value_head(core), hidden_out.squeeze(0)

    def forward_sequence(
        self,
        obs: torch.Tensor,
        scalars: torch.Tensor,
        resets: torch.Tensor,
        hidden: torch.Tensor,
        channels_last: bool = False,
        mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Training pass over obs [B,T,3,W,W], scalars [B,T,4], resets [B,T] from hidden [B,H].

        The convolutional encoder runs on all B*T steps at once (that is where the compute
        is); with `mask` [B,T] it runs only on the steps where mask is 1 and the features
        of the other (padded) steps are zero, which saves the encoder's work on padding
        without changing any valid step's output as long as padding only follows the valid
        steps of a sequence (the data contract). `obs` may be uint8; it is converted to
        float after the padded steps are dropped. The GRU then runs through time with the
        hidden state zeroed exactly where `resets` is 1, matching what the Rust side does at
        inference: the chunk is cut at every step where some row resets and each piece is
        one nn.GRU call. The recurrence runs in float32 even under bf16 autocast so that
        rounding does not accumulate in the carried state. Returns logits [B,T,5], values
        [B,T,1] and the final hidden [B,H].
        """
        b, t = obs.shape[:2]
        flat_obs = obs.flatten(0, 1)
        flat_scalars = scalars.flatten(0, 1)
        if mask is not None:
            index = mask.flatten().nonzero().squeeze(1)
            flat_obs, flat_scalars = flat_obs[index], flat_scalars[index]
        flat_obs = flat_obs.float()
        if channels_last:
            flat_obs = flat_obs.contiguous(memory_format=torch.channels_last)
        encoded = self.encode(flat_obs, flat_scalars)
        if mask is not None:
            features = encoded.new_zeros(b * t, encoded.shape[1]).index_copy(0, index, encoded)
        else:
            features = encoded
        features = features.view(b, t, -1)
        keep = 1.0 - resets.to(torch.float32)
        # Segment starts: 0 and every later step where any row resets.
        cuts = [0] + [s for s in (resets[:, 1:].sum(0).nonzero().flatten() + 1).tolist()] + [t]
        with torch.autocast(device_type=obs.device.type, enabled=False):
            features = features.float()
            h = hidden.float().unsqueeze(0)
            cores = []
            for start, end in zip(cuts[:-1], cuts[1:]):
                h = h * keep[:, start].view(1, b, 1)
                core, h = self.gru(features[:, start:end], h)
                cores.append(core)
            core = torch.cat(cores, dim=1)
        return self.policy_head(core), self.value_head(core), h.squeeze(0)
