"""The policy kept mirror-symmetric while PPO trains it (``TrainingConfig.mirror_symmetry``).

The task is symmetric under the mirror through the body's x-z plane (``y``: y -> -y) and,
for the flight itself, through its y-z plane (``x``: x -> -x): the quadrotor, Betaflight's
rate curves and mixer, the gripper's fingers (centred under the body, closing along y)
and the randomisation map onto themselves. Under a mirror some observation entries change
sign (:data:`OBS_ODD`) and so do some actions (:data:`ACTION_ODD`). A policy that respects
it, ``a(M s) = M a(s)``, commands exactly zero of each odd action in every state the mirror
leaves unchanged: under ``y`` zero roll and yaw rate, under ``x`` zero pitch and yaw rate,
so no output bias holds the drone at a constant yaw or horizontal offset from its target.

The paper's network (17 -> 64 -> 64 -> 5, tanh) does so exactly when the mirrors permute
its hidden units in blocks: with G the group the chosen mirrors generate (2 or 4
elements), hidden unit ``b * n/|G| + j`` of block b goes to block ``b xor g`` under the
element g, and for every g, ``W1 M_g = P_g W1``, ``P_g b1 = b1``, ``W2 P_g = P_g W2``,
``P_g b2 = b2``, ``W3 P_g = A_g W3``, ``A_g b3 = b3`` (M_g, A_g the observation and action
sign flips; tanh is odd and element-wise, so it commutes with P_g). The weights are
projected onto that subspace (their average over G) before training and after every
optimiser step; the file the runtime flies is the same plain MLP. The observation must be
normalised with mean 0 (``obs_scale``), or the shift would break the symmetry.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from swooper_rt.control.contract import ACT_DIM, ACTION_LAYOUT, OBS_DIM, OBS_LAYOUT

OBS_ODD = {
    "y": ("pos_err_y", "roll", "yaw_err", "vel_y", "omega_x", "omega_z", "prev_rate_x",
          "prev_rate_z"),
    "x": ("pos_err_x", "pitch", "yaw_err", "vel_x", "omega_y", "omega_z", "prev_rate_y",
          "prev_rate_z"),
}  # fmt: skip
"""Observation entries each mirror flips."""
ACTION_ODD = {"y": ("rate_x", "rate_z"), "x": ("rate_y", "rate_z")}
"""Actions each mirror flips."""
MIRRORS = ("y", "xy")
"""The symmetry groups a config can ask for: the y mirror, or both mirrors."""


def mirror_signs(layout: tuple[str, ...], odd: tuple[str, ...]) -> np.ndarray:
    """+1 / -1 per entry of ``layout``: -1 where the mirror flips its sign."""
    return np.array([-1.0 if name in odd else 1.0 for name in layout])


def group_signs(mirrors: str) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Observation and action signs of every element of the group ``mirrors`` generates,
    element g = (bit i set: mirror ``mirrors[i]`` applied); element 0 is the identity."""
    obs, act = [], []
    for g in range(2 ** len(mirrors)):
        o, a = np.ones(OBS_DIM), np.ones(ACT_DIM)
        for i, m in enumerate(mirrors):
            if g >> i & 1:
                o = o * mirror_signs(OBS_LAYOUT, OBS_ODD[m])
                a = a * mirror_signs(ACTION_LAYOUT, ACTION_ODD[m])
        obs.append(o)
        act.append(a)
    return obs, act


def block_permutation(n: int, g: int, order: int) -> np.ndarray:
    """Indices of the hidden units that element ``g`` of a group of ``order`` maps onto:
    n units in ``order`` blocks, block b to block ``b xor g``."""
    if n % order:
        raise ValueError(f"a symmetric layer needs a width divisible by {order}, got {n}")
    k = n // order
    return np.concatenate([np.arange(k) + (b ^ g) * k for b in range(order)])


def mirror_image(
    ws: list[np.ndarray], bs: list[np.ndarray], g: int, mirrors: str
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The image of an MLP's layers (``w`` shaped (out, in)) under group element ``g``:
    the network computing ``A_g a(M_g s)``."""
    obs, act = group_signs(mirrors)
    order = len(obs)
    last = len(ws) - 1
    out_w, out_b = [], []
    for k, (w, b) in enumerate(zip(ws, bs, strict=True)):
        if k == last:
            w2, b2 = w * act[g][:, None], b * act[g]
        else:
            perm = block_permutation(w.shape[0], g, order)
            w2, b2 = w[perm], b[perm]
        cols = obs[g][None, :] if k == 0 else None
        w2 = w2 * cols if cols is not None else w2[:, block_permutation(w.shape[1], g, order)]
        out_w.append(w2)
        out_b.append(b2)
    return out_w, out_b


def symmetrize(
    ws: list[np.ndarray], bs: list[np.ndarray], mirrors: str
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The MLP's projection onto the symmetric subspace: its average over the group."""
    order = 2 ** len(mirrors)
    images = [mirror_image(ws, bs, g, mirrors) for g in range(order)]
    w_avg = [sum(im[0][k] for im in images) / order for k in range(len(ws))]
    b_avg = [sum(im[1][k] for im in images) / order for k in range(len(bs))]
    return w_avg, b_avg


def symmetry_error(ws: list[np.ndarray], bs: list[np.ndarray], mirrors: str) -> float:
    """Largest weight change the projection would make (0: symmetric)."""
    pw, pb = symmetrize(ws, bs, mirrors)
    return max(
        max(float(np.max(np.abs(a - b))) for a, b in zip(ws, pw, strict=True)),
        max(float(np.max(np.abs(a - b))) for a, b in zip(bs, pb, strict=True)),
    )


class MirrorProjection:
    """Keeps an SB3 ``ActorCriticPolicy``'s actor (``mlp_extractor.policy_net`` and
    ``action_net``) symmetric under ``mirrors`` (:data:`MIRRORS`): :meth:`project` now, and
    after every step of the policy's optimiser once :meth:`attach`\\ ed."""

    def __init__(self, policy: Any, mirrors: str) -> None:
        import torch.nn as nn

        if mirrors not in MIRRORS:
            raise ValueError(f"mirror symmetry {mirrors!r}: expected one of {MIRRORS}")
        net = policy.mlp_extractor.policy_net
        self.layers = [m for m in net if isinstance(m, nn.Linear)] + [policy.action_net]
        if self.layers[0].in_features != OBS_DIM or self.layers[-1].out_features != ACT_DIM:
            raise ValueError("not the 17 -> ... -> 5 actor of the observation contract")
        self.policy = policy
        self.mirrors = mirrors
        self._handle = None

    def project(self) -> None:
        """Replace the actor's weights by their average over the group."""
        import torch

        with torch.no_grad():
            ws = [m.weight.detach().cpu().numpy().astype(np.float64) for m in self.layers]
            bs = [m.bias.detach().cpu().numpy().astype(np.float64) for m in self.layers]
            pw, pb = symmetrize(ws, bs, self.mirrors)
            for m, w, b in zip(self.layers, pw, pb, strict=True):
                m.weight.copy_(torch.as_tensor(w, dtype=m.weight.dtype))
                m.bias.copy_(torch.as_tensor(b, dtype=m.bias.dtype))

    def attach(self) -> None:
        """Project now and after every optimiser step from here on."""
        self.project()
        if self._handle is None:
            self._handle = self.policy.optimizer.register_step_post_hook(lambda *_: self.project())
