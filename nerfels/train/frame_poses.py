"""A learnable pose correction per training frame: photometric bundle adjustment of the
auto-decoder (BARF, Lin et al. 2021; NeRF--, Wang et al. 2021, for scene NeRFs).

Every crop of a mined set was placed with its frame's file pose, ``T_nerfel_cam =
T_world_nerfel^-1 T_world_cam``.  With ``TrainConfig.frame_pose_lr > 0`` each frame ``f``
gets a twist ``xi_f = [omega, v]`` (``[6]``, rotation first, radians and metres, in the
camera frame; ``nerfels.geometry.se3``'s order) applied on the camera side of every one of
that frame's crops,

    T_nerfel_cam'(xi_f) = T_nerfel_cam Exp(xi_f),     i.e.  T_world_cam' = T_world_cam Exp(xi_f),

and the training rays are regenerated from the corrected camera each batch,
differentiably: with ``d_c`` a ray's ``z = 1`` direction in the crop camera and
``Exp(xi) = [[R_x, t_x], [0, 1]]``,

    o = R_nc t_x + t_nc,     d = R_nc R_x d_c.

The depth targets are camera-frame ``z`` and stay (``d`` keeps ``z = 1`` in the corrected
camera, so the ray parameter is still its z-depth).  Which pixels are drawn (inside /
free, ``nerfels.render.crops.classify_pixels``) stays as the file pose classified them.

Gauge.  A common motion of every camera against the Nerfels is weakly observable (the
codes and textures can follow it), and an unobserved one would move every Nerfel's
content away from the frames the model is used with.  So after every step the mean twist
over the frames that have training crops is removed (``sum_f xi_f = 0``: the corrections
are relative, the Nerfels stay in the file poses' mean frame); frames without a training
crop get no gradient and stay at 0.  ``frame_pose_prior`` adds ``w * mean_f |xi_f|^2`` to
the loss (default 0: the mean removal alone fixes the gauge).

The corrections have their own Adam, so the decoder's optimiser state and schedule are
untouched and a model trained without them resumes with them.  Its rate is
``frame_pose_lr``, ramped linearly from 0 over ``frame_pose_warmup`` of their steps, times
the decoder's decay factor ``lr_final_factor ** p`` (``p`` the trainer's progress): the
corrections follow the decoder's schedule, as BARF decays its pose rate with the network's.
A run resumed after its schedule ended (``p = 1``: the shipped models, whose time limit is
spent) trains both at ``lr_final_factor`` of their rates.
With ``frame_pose_lr = 0`` none of this is built and training is bit for bit as before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from nerfels.errors import ConfigError
from nerfels.geometry.se3 import se3_exp

FORMAT_KEY = "frame_poses"  # model.pt's top-level key (data only: tensors, numbers, strings)
CONVENTION = "T_world_cam <- T_world_cam Exp(xi), xi = [omega (rad), v (m)] in the camera frame"


def corrected_rays(xi: Tensor,  # [..., 6] twist of each ray's frame
                   R_nc: Tensor,  # [..., 3, 3] the crop camera's rotation in its Nerfel frame (file pose)
                   t_nc: Tensor,  # [..., 3] the crop camera's centre in its Nerfel frame (file pose)
                   d_cam: Tensor,  # [..., 3] z = 1 ray direction in the crop camera
                   ) -> tuple[Tensor, Tensor]:
    """Origins and directions ``[..., 3]`` in the Nerfel frame of rays from the corrected
    camera ``T_nerfel_cam Exp(xi)`` (module docstring); differentiable in ``xi``."""
    E = se3_exp(xi)  # [..., 4, 4]
    o = (R_nc @ E[..., :3, 3:])[..., 0] + t_nc
    d = (R_nc @ (E[..., :3, :3] @ d_cam[..., None]))[..., 0]
    return o, d


def correct_poses(T_nerfel_cam: np.ndarray,  # [M, 4, 4]
                  frame_index: np.ndarray,  # [M] into the twists' rows
                  twist: np.ndarray | Tensor,  # [F, 6]
                  ) -> np.ndarray:
    """``T_nerfel_cam[m] Exp(twist[frame_index[m]])`` ``[M, 4, 4]`` float64: the crops
    placed with the corrected frame poses (validation at the corrected poses, tests)."""
    xi = torch.as_tensor(np.asarray(twist, np.float64))[torch.as_tensor(np.asarray(frame_index, np.int64))]
    E = se3_exp(xi).numpy()
    return np.asarray(T_nerfel_cam, np.float64) @ E


@dataclass(frozen=True)
class FrameRays:
    """What :class:`FramePoses` needs of one ``RaySet``: per crop its file pose and frame,
    per ray its camera-frame direction."""

    R_nc: Tensor  # [M, 3, 3] float64
    t_nc: Tensor  # [M, 3] float64
    frame: Tensor  # [M] long, the crop's frame (row of the twists)
    d_cam: Tensor  # [R, 3] float64, z = 1 in the crop camera


class FramePoses:
    """One twist per frame and its optimiser (module docstring); bound to the ``RaySet``
    it corrects with :meth:`bind` before training.

    ``observed[f]``: frame ``f`` has at least one training crop (only those move and
    enter the gauge's mean).
    """

    def __init__(self, n_frames: int, *, lr: float, warmup: int = 100, prior: float = 0.0,
                 frame_names: Sequence[str] | None = None):
        if n_frames < 1:
            raise ConfigError(f"frame poses need at least one frame, got {n_frames}")
        if not (math.isfinite(lr) and lr >= 0) or warmup < 0 or not (math.isfinite(prior) and prior >= 0):
            raise ConfigError(f"frame poses: lr >= 0, warmup >= 0 and prior >= 0 expected, got {lr}, {warmup}, {prior}")
        self.lr, self.warmup, self.prior = float(lr), int(warmup), float(prior)
        self.frame_names = tuple(str(n) for n in frame_names) if frame_names is not None else None
        if self.frame_names is not None and len(self.frame_names) != n_frames:
            raise ConfigError(f"{len(self.frame_names)} frame names for {n_frames} frames")
        self.twist = torch.nn.Parameter(torch.zeros(n_frames, 6, dtype=torch.float64))
        self.observed = torch.zeros(n_frames, dtype=torch.bool)
        self.optimizer = torch.optim.Adam([self.twist], lr=self.lr)
        self.steps = 0  # optimiser steps taken (all sessions), for the warm-up
        self._bound: tuple[int, FrameRays] | None = None

    @property
    def n_frames(self) -> int:
        return int(self.twist.shape[0])

    # ---- binding to the training rays
    def bind(self, rays, crop_frame: np.ndarray,  # [M] frame of each crop of ``rays``
             T_nerfel_cam: np.ndarray,  # [M, 4, 4] the crops' file poses (as ``rays`` was built from)
             ) -> "FramePoses":
        """Bind to ``rays`` (a ``RaySet`` built from crops whose frames and file poses are
        given); marks the frames with a crop as observed.  Returns self."""
        T = torch.as_tensor(np.asarray(T_nerfel_cam, np.float64))
        frame = torch.as_tensor(np.asarray(crop_frame, np.int64))
        if T.shape != (rays.o.shape[0], 4, 4) or frame.shape != (rays.o.shape[0],):
            raise ConfigError(f"frame poses: {rays.o.shape[0]} crops in the rays, {tuple(T.shape)} poses and "
                              f"{tuple(frame.shape)} frames given")
        if len(frame) and (int(frame.min()) < 0 or int(frame.max()) >= self.n_frames):
            raise ConfigError(f"frame poses: a crop's frame lies outside 0..{self.n_frames - 1}")
        R, t = T[:, :3, :3], T[:, :3, 3]
        # the ray's camera-frame direction: d = R_nc d_c (crop_rays), so d_c = R_nc^T d
        d_cam = (R[rays.crop].transpose(-1, -2) @ rays.d.double()[..., None])[..., 0]
        d_cam = d_cam / d_cam[:, 2:3]  # exactly z = 1 again (d was stored in float32)
        self.observed = torch.zeros(self.n_frames, dtype=torch.bool)
        self.observed[frame[torch.unique(rays.crop)]] = True
        self._bound = (id(rays), FrameRays(R_nc=R, t_nc=t, frame=frame, d_cam=d_cam))
        return self

    def _rays_of(self, rays) -> FrameRays:
        if self._bound is None or self._bound[0] != id(rays):
            raise ConfigError("frame poses are bound to another RaySet (FramePoses.bind the one trained on)")
        return self._bound[1]

    def batch(self, rays, i: Tensor, batch_at) -> Any:
        """``batch_at(rays, i)`` with each ray's origin and direction regenerated from its
        frame's corrected camera (float32, differentiable in ``twist``)."""
        fr = self._rays_of(rays)
        crop = rays.crop[i]
        o, d = corrected_rays(self.twist[fr.frame[crop]], fr.R_nc[crop], fr.t_nc[crop], fr.d_cam[i])
        b = batch_at(rays, i)
        return type(b)(o=o.to(rays.d.dtype), d=d.to(rays.d.dtype), nerfel=b.nerfel, rgb=b.rgb, depth=b.depth, inside=b.inside)

    # ---- optimisation
    def prior_loss(self) -> Tensor:
        """``prior * mean over observed frames of |xi_f|^2`` (0 without a prior)."""
        if self.prior == 0 or not bool(self.observed.any()):
            return torch.zeros((), dtype=torch.float64)
        return self.prior * (self.twist[self.observed] ** 2).sum(-1).mean()

    def current_lr(self, progress: float | None = None, final_factor: float = 1.0) -> float:
        """The next step's rate: ``lr`` ramped linearly over the first ``warmup`` steps, times
        ``final_factor ** progress`` (the decoder's decay; none without ``progress``)."""
        ramp = 1.0 if self.warmup == 0 else min(1.0, (self.steps + 1) / self.warmup)
        decay = 1.0 if progress is None else final_factor ** min(max(float(progress), 0.0), 1.0)
        return self.lr * ramp * decay

    def zero_grad(self) -> None:
        self.optimizer.zero_grad(set_to_none=True)

    def step(self, progress: float | None = None, final_factor: float = 1.0) -> None:
        """One Adam step on the twists at :meth:`current_lr`, then the gauge: unobserved
        frames back at 0, the observed frames' mean twist removed."""
        lr = self.current_lr(progress, final_factor)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.optimizer.step()
        self.steps += 1
        self.project_()

    @torch.no_grad()
    def project_(self) -> None:
        """The gauge (module docstring), in place."""
        self.twist[~self.observed] = 0.0
        if bool(self.observed.any()):
            self.twist[self.observed] -= self.twist[self.observed].mean(0)

    # ---- state
    def state_dict(self) -> dict:
        """Tensors, numbers and strings only (``model.pt`` is read without running code)."""
        return {"twist": self.twist.detach().clone(), "observed": self.observed.clone(),
                "optimizer": self.optimizer.state_dict(), "steps": self.steps, "lr": self.lr,
                "warmup": self.warmup, "prior": self.prior, "convention": CONVENTION,
                "frame_names": list(self.frame_names) if self.frame_names is not None else None}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned (the twists, their Adam state and step
        count); ``lr``, ``warmup`` and ``prior`` stay this object's (a resumed run may change them)."""
        twist = state["twist"]
        if tuple(twist.shape) != tuple(self.twist.shape):
            raise ConfigError(f"stored frame poses have shape {tuple(twist.shape)}, this run needs "
                              f"{tuple(self.twist.shape)} (a different mined set?)")
        names = state.get("frame_names")
        if names is not None and self.frame_names is not None and tuple(names) != self.frame_names:
            raise ConfigError("stored frame poses belong to other frames (a different mined set?)")
        with torch.no_grad():
            self.twist.copy_(twist.to(self.twist))
        if "optimizer" in state:
            self.optimizer.load_state_dict(state["optimizer"])
        self.steps = int(state.get("steps", 0))

    def to_data(self) -> dict:
        """What ``model.pt`` keeps for readers (:func:`read_frame_poses`): the twists, which
        frames moved, the frame names and the convention."""
        return {"twist": self.twist.detach().clone(), "observed": self.observed.clone(),
                "frame_names": list(self.frame_names) if self.frame_names is not None else None,
                "convention": CONVENTION}


def sizes(twist: np.ndarray | Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Per frame the correction's rotation angle (degrees) and camera-centre shift (cm):
    ``|omega|`` and ``|t|`` of ``Exp(xi) = [[R, t], [0, 1]]``, ``[F]`` each."""
    xi = torch.as_tensor(np.asarray(twist, np.float64))
    E = se3_exp(xi).numpy()
    rot = np.degrees(np.linalg.norm(xi[:, :3].numpy(), axis=-1))
    return rot, 100.0 * np.linalg.norm(E[:, :3, 3], axis=-1)


def report(poses: FramePoses, crops_per_frame: np.ndarray | None = None) -> dict:
    """model.json's ``frame_poses``: the settings, the gauge, and per frame the correction
    in degrees and cm (median, 90th percentile and max over the observed frames)."""
    twist = poses.twist.detach().numpy()
    rot, trans = sizes(twist)
    t_cm = 100.0 * se3_exp(torch.as_tensor(twist)).numpy()[:, :3, 3]  # [F, 3]
    obs = poses.observed.numpy()

    def stats(x: np.ndarray) -> dict:
        x = x[obs]
        if not len(x):
            return {"median": None, "p90": None, "max": None}
        return {"median": float(np.median(x)), "p90": float(np.percentile(x, 90)), "max": float(x.max())}

    names = poses.frame_names or tuple(str(f) for f in range(poses.n_frames))
    per_frame = []
    for f in range(poses.n_frames):
        per_frame.append({"frame": names[f], "observed": bool(obs[f]),
                          **({} if crops_per_frame is None else {"train_crops": int(crops_per_frame[f])}),
                          "rotation_deg": round(float(rot[f]), 5), "translation_cm": round(float(trans[f]), 4),
                          "omega_deg": [round(float(x), 5) for x in np.degrees(twist[f, :3])],
                          "t_cm": [round(float(x), 4) for x in t_cm[f]]})
    return {"lr": poses.lr, "warmup": poses.warmup, "prior": poses.prior, "steps": poses.steps,
            "convention": CONVENTION,
            "gauge": "mean twist over the observed frames removed after every step; unobserved frames held at 0",
            "n_frames": poses.n_frames, "n_observed": int(obs.sum()),
            "rotation_deg": stats(rot), "translation_cm": stats(trans), "per_frame": per_frame}


def for_mined(mined, rays, config) -> FramePoses:
    """The corrections of ``mined``'s frames for the training ``rays`` (``RaySet.from_mined``'s
    default rows: the training crops), with ``config``'s ``frame_pose_*`` settings."""
    rows = np.flatnonzero(~np.asarray(mined.is_val))
    poses = FramePoses(len(mined.frame_names), lr=config.frame_pose_lr, warmup=config.frame_pose_warmup,
                       prior=config.frame_pose_prior, frame_names=mined.frame_names)
    return poses.bind(rays, np.asarray(mined.frame_index)[rows], np.asarray(mined.T_nerfel_cam)[rows])


@dataclass(frozen=True)
class FrameCorrections:
    """The corrections stored in a ``model.pt`` (:func:`read_frame_poses`)."""

    frame_names: tuple[str, ...]
    twist: np.ndarray  # [F, 6] float64, CONVENTION
    observed: np.ndarray  # [F] bool

    def of(self, name: str) -> np.ndarray:
        """The twist ``[6]`` of the frame called ``name`` (KeyError if it is not one)."""
        return self.twist[self.frame_names.index(str(name))]

    def T(self, name: str) -> np.ndarray:
        """``Exp(xi)`` ``[4, 4]`` of frame ``name``: its corrected pose is ``T_world_cam @ T(name)``."""
        return se3_exp(torch.as_tensor(self.of(name))).numpy()


def read_frame_poses(path) -> FrameCorrections | None:
    """The frame corrections of the model file ``path`` (read without running code), or
    None when it was trained without them."""
    from nerfels.train.checkpoint import load_checkpoint

    data = load_checkpoint(path).frame_poses
    if not data:
        return None
    names = data.get("frame_names")
    twist = np.asarray(data["twist"], np.float64)
    return FrameCorrections(frame_names=tuple(names) if names else tuple(str(f) for f in range(len(twist))),
                            twist=twist, observed=np.asarray(data["observed"], bool))

