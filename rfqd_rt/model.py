"""Probabilistic ensemble dynamics model (PETS: Chua et al. 2018; as in DA-QD).

``members`` Gaussian MLPs, batched as one set of ensemble weight tensors (every layer is one
``baddbmm`` over the members, never a Python loop over them). Each member maps the
yaw-invariant part of the state and the controller's action at one model step to a
Gaussian over the *change* of state over that step (see :mod:`rfqd_rt.state`):

- input, 57 numbers: the 33 invariant state numbers and the 24 action numbers of
  :func:`rfqd_rt.controller.step_actions`;
- output, 36 numbers: the planar displacement in the heading frame at the step's start
  (dx, dy), the heading change, and the change of the 33 invariant numbers.

Inputs and outputs are normalised by the mean and standard deviation of the training data,
refitted at every retraining. Log-variances are soft-clamped between learned bounds
(softplus), the bounds themselves kept from drifting apart by a small penalty. Training
minimises the Gaussian negative log-likelihood with Adam; every member trains on its own
bootstrap resample; a holdout split stops training when its NLL stops improving and the
best weights are kept; retraining starts from the current weights (warm start). With
``model.mirror_augment`` every transition's left-right mirror image (:mod:`rfqd_rt.symmetry`)
is trained on too, with ``model.turn_augment`` its quarter-turn images, each on the same
side of the holdout split as its original; with ``model.images_per_epoch`` an epoch runs
over only that many images' worth of each member's rows, drawn afresh every epoch (all 8
images seen over the epochs at the mirror images' compute).

Rollouts run all candidates and all members at once, each member propagating its own mean
prediction; the descriptor is the members' mean final position, the disagreement the
spread (RMS distance to that mean) of the members' final positions. Asked for
(``predictive=True``: the BSP's shortlist), a rollout also gives the *predictive* spread of
the end point, ``sqrt(disagreement^2 + a^2)`` with ``a^2`` the members' mean of the
per-step variances they predict for (dx, dy), summed over the steps (moment matching, the
steps' noise taken as independent): the disagreement alone leaves out the noise the model
knows it cannot predict (measured: results/2026-12-24-model-accuracy-offline.md).

Weights (with normaliser and optimiser state) save to and load from ``safetensors`` bytes:
no pickle anywhere.
"""

# Long module: the network, the normalising wrapper and the trainer, each small, side by side.

from __future__ import annotations

import itertools
import json
import math
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass

import numpy as np
import safetensors.torch
import torch
from torch import nn
from torch.nn import functional

from rfqd_rt.config import ControllerConfig, ModelConfig
from rfqd_rt.controller import step_actions
from rfqd_rt.state import INVARIANT_DIM, STATE_DIM, split_state
from rfqd_rt.symmetry import image_transitions, images_per_epoch, training_images
from rfqd_rt.task import arc_fitness_batch

# The data the model trains on, defined without torch (re-exported here).
from rfqd_rt.transitions import ACTION_DIM, TrainReport, Transitions, execution_transitions

__all__ = [
    "ACTION_DIM",
    "INPUT_DIM",
    "OUTPUT_DIM",
    "ProbabilisticEnsemble",
    "Rollout",
    "TrainReport",
    "Transitions",
    "execution_transitions",
    "model_targets",
]

INPUT_DIM = INVARIANT_DIM + ACTION_DIM  # 57
OUTPUT_DIM = 3 + INVARIANT_DIM  # 36
_FORMAT = "rfqd-ensemble/1"


@dataclass(frozen=True, slots=True)
class Rollout:
    descriptors: np.ndarray  # (n, 2): members' mean final (x, y) in the start frame (m)
    fitness: np.ndarray  # (n,): arc fitness of the mean final pose
    heading_change: np.ndarray  # (n,): members' circular-mean final heading (rad)
    disagreement: np.ndarray  # (n,): RMS distance of members' final (x, y) to their mean (m)
    member_descriptors: np.ndarray  # (members, n, 2)
    trajectories: np.ndarray | None  # (members, n, steps + 1, 3): x, y, yaw; None if not asked
    # (n,): the largest tilt from upright (rad) of the members' mean roll and pitch along the
    # imagined execution, start included: what the BSP holds against robot.fall_tilt_rad.
    max_tilt_rad: np.ndarray | None = None
    # (n,): the predictive spread of the final (x, y) (module docstring), m; None if not asked.
    end_std_m: np.ndarray | None = None


def _tilt(invariant: torch.Tensor) -> torch.Tensor:
    """Tilt from upright (rad) of invariant states (..., 33): roll and pitch at 1 and 2."""
    cos_tilt = torch.cos(invariant[..., 1]) * torch.cos(invariant[..., 2])
    return torch.arccos(torch.clamp(cos_tilt, -1.0, 1.0))


def model_targets(states: np.ndarray, next_states: np.ndarray) -> np.ndarray:
    """What the model predicts for each transition: (n, 36) (module docstring)."""
    pose, invariant = split_state(states)
    next_pose, next_invariant = split_state(next_states)
    yaw = pose[:, 2]
    dx, dy = next_pose[:, 0] - pose[:, 0], next_pose[:, 1] - pose[:, 1]
    c, s = np.cos(yaw), np.sin(yaw)
    dyaw = np.remainder(next_pose[:, 2] - yaw + math.pi, 2 * math.pi) - math.pi
    return np.concatenate(
        [np.stack([c * dx + s * dy, -s * dx + c * dy, dyaw], axis=1), next_invariant - invariant],
        axis=1,
    )


class _EnsembleMLP(nn.Module):
    """``members`` MLPs as stacked weights: x (members, batch, in) -> mean, log-variance."""

    def __init__(self, members: int, inputs: int, hidden: int, layers: int, outputs: int) -> None:
        super().__init__()
        sizes = [inputs] + [hidden] * layers + [2 * outputs]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(sizes):
            w = torch.empty(members, fan_in, fan_out)
            nn.init.trunc_normal_(w, std=1.0 / (2.0 * math.sqrt(fan_in)))
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(torch.zeros(members, 1, fan_out)))
        self.max_logvar = nn.Parameter(torch.full((1, 1, outputs), 0.5))
        self.min_logvar = nn.Parameter(torch.full((1, 1, outputs), -10.0))
        self.outputs = outputs

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = functional.silu(x)
        mean, logvar = x[..., : self.outputs], x[..., self.outputs :]
        logvar = self.max_logvar - functional.softplus(self.max_logvar - logvar)
        logvar = self.min_logvar + functional.softplus(logvar - self.min_logvar)
        return mean, logvar

    def mean_only(self, x: torch.Tensor) -> torch.Tensor:
        """The mean head alone (rollouts skip the variance half of the last layer)."""
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if i == last:
                return torch.baddbmm(b[..., : self.outputs], x, w[..., : self.outputs])
            x = functional.silu(torch.baddbmm(b, x, w))
        raise AssertionError("unreachable")


def _nll(mean: torch.Tensor, logvar: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Gaussian negative log-likelihood per output dimension (constant dropped)."""
    return 0.5 * ((mean - target) ** 2 * torch.exp(-logvar) + logvar).mean()


def device_problem(device: str) -> str | None:
    """Why this torch cannot compute on ``device`` (``model.device``), or None if it can."""
    try:
        where = torch.device(device)
    except (RuntimeError, ValueError) as err:
        return f"model.device = {device!r}: not a torch device ({err})"
    if where.type == "cuda" and not torch.cuda.is_available():
        build = "a CPU build" if torch.version.cuda is None else f"CUDA {torch.version.cuda}"
        return (f"model.device = {device!r}: this torch ({torch.__version__}, {build}) sees "
                "no CUDA device; use 'cpu', or a CUDA build of torch on a GPU host")  # fmt: skip
    if (
        where.type == "cuda"
        and where.index is not None
        and where.index >= torch.cuda.device_count()
    ):
        return f"model.device = {device!r}: this host has {torch.cuda.device_count()} CUDA devices"
    if where.type == "mps" and not torch.backends.mps.is_available():
        return f"model.device = {device!r}: this torch has no MPS device"
    if where.type not in ("cpu", "cuda", "mps"):
        return f"model.device = {device!r}: one of cpu, cuda, cuda:N, mps"
    return None


@dataclass(frozen=True)
class _TrainingSet:
    """One retraining's normalised rows: all of them, the training indices, the holdout's."""

    x: torch.Tensor
    y: torch.Tensor
    train: np.ndarray
    epoch_rows: int
    x_hold: torch.Tensor
    y_hold: torch.Tensor


class ProbabilisticEnsemble:
    """The dynamics model of RF-QD: train on transitions, roll controllers out in imagination."""

    def __init__(
        self,
        config: ModelConfig,
        controller: ControllerConfig,
        *,
        control_hz: float,
        seed: int = 0,
    ) -> None:
        self.config = config
        self.controller = controller
        self.control_hz = control_hz
        self.steps = round(controller.execution_s * config.step_hz)
        self.device = torch.device(config.device)
        if config.threads:
            torch.set_num_threads(config.threads)
        generator_state = torch.random.get_rng_state()
        torch.manual_seed(seed)  # initial weights depend on the seed only
        try:
            self.net = _EnsembleMLP(
                config.members, INPUT_DIM, config.hidden_units, config.hidden_layers, OUTPUT_DIM
            ).to(self.device)
        finally:
            torch.random.set_rng_state(generator_state)
        # fused: one kernel per step instead of ~10 element-wise passes (a fifth of an epoch).
        self.optimizer = torch.optim.Adam(
            self.net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay,
            fused=True,
        )  # fmt: skip
        self._in_mean = torch.zeros(INPUT_DIM, device=self.device)
        self._in_std = torch.ones(INPUT_DIM, device=self.device)
        self._out_mean = torch.zeros(OUTPUT_DIM, device=self.device)
        self._out_std = torch.ones(OUTPUT_DIM, device=self.device)
        self.version = 0
        self.trained_on = 0

    @property
    def members(self) -> int:
        return self.config.members

    @property
    def trained(self) -> bool:
        return self.version > 0

    # -- features ------------------------------------------------------------------------------

    def _tensor(self, array: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(array, dtype=np.float32), device=self.device)

    def normalize_inputs(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self._in_mean) / self._in_std

    def denormalize_outputs(self, y: torch.Tensor) -> torch.Tensor:
        return y * self._out_std + self._out_mean

    def normalize_outputs(self, y: torch.Tensor) -> torch.Tensor:
        return (y - self._out_mean) / self._out_std

    def _inputs(self, transitions: Transitions) -> np.ndarray:
        _, invariant = split_state(transitions.states)
        return np.concatenate([invariant, transitions.actions], axis=1)

    def predict(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-member mean and variance of the 36 targets: (members, n, 36) each."""
        _, invariant = split_state(states)
        x = self._tensor(np.concatenate([invariant, actions], axis=1))
        with torch.inference_mode():
            mean, logvar = self.net(self.normalize_inputs(x).expand(self.members, -1, -1))
            mean = self.denormalize_outputs(mean)
            var = torch.exp(logvar) * self._out_std**2
        return mean.cpu().numpy().astype(np.float64), var.cpu().numpy().astype(np.float64)

    # -- training ------------------------------------------------------------------------------

    def train(
        self,
        transitions: Transitions,
        rng: np.random.Generator,
        *,
        on_epoch: Callable[[int, float], None] | None = None,
    ) -> TrainReport:
        """Retrain on ``transitions`` (warm start); keeps the weights of the best holdout epoch.

        ``on_epoch(epochs_done, holdout_nll)`` is called after every epoch (progress reports:
        the learner node tells the daemon how far a long retraining has got).
        """
        start = time.perf_counter()
        n = len(transitions)
        if n < 2:
            raise ValueError(f"train: {n} transitions, need at least 2")
        c = self.config
        data = self._training_set(transitions, rng)
        best_mse, nll_before = self._holdout_scores(data)
        best_nll = nll_before
        best_state = self._weights_copy()
        epochs_of = self._epochs(data, self._bootstrap(data, rng))
        stale = epochs = 0
        train_nll = math.nan
        for epoch_nll in itertools.islice(epochs_of, c.max_epochs):
            epochs, train_nll = epochs + 1, epoch_nll
            mse, nll = self._holdout_scores(data)
            if on_epoch is not None:
                on_epoch(epochs, nll)
            # Early stop on holdout NLL (what is trained): selecting on MSE let the variance
            # heads overfit small buffers (holdout NLL rose while MSE fell).
            if nll < best_nll - 1e-3 * max(1.0, abs(best_nll)):
                best_mse, best_nll, best_state, stale = mse, nll, self._weights_copy(), 0
            else:
                stale += 1
                if stale >= c.patience:
                    break
        self.net.load_state_dict(best_state)
        self.version += 1
        self.trained_on = n
        return TrainReport(
            transitions=n,
            epochs=epochs,
            train_nll=train_nll,
            holdout_mse=best_mse,
            holdout_nll=best_nll,
            holdout_nll_before=nll_before,
            duration_s=time.perf_counter() - start,
        )

    def _training_set(self, transitions: Transitions, rng: np.random.Generator) -> _TrainingSet:
        """The normalised inputs and targets of ``transitions`` and their images, split into
        training and holdout rows; refits the normalisation."""
        c = self.config
        n = len(transitions)
        inputs = self._inputs(transitions)
        targets = model_targets(transitions.states, transitions.next_states)
        order = rng.permutation(n)
        n_hold = max(1, min(c.max_holdout, round(n * c.holdout_fraction)))
        hold, train = order[:n_hold], order[n_hold:]
        if len(train) == 0:
            train = hold
        images = training_images(mirror=c.mirror_augment, turns=c.turn_augment)[1:]
        # Rows a member trains on per epoch: its whole bootstrap, or (model.images_per_epoch)
        # as many images' worth of it, a fresh draw each epoch; the images are what a small
        # buffer lacks, their compute is what a run is charged for.
        epoch_rows = len(train) * images_per_epoch(len(images) + 1, c.images_per_epoch)
        if images:
            # Each image on its original's side of the split: a holdout transition's twin in
            # the training set would make the holdout judge what was trained on.
            imaged = [image_transitions(transitions, image) for image in images]
            inputs = np.concatenate([inputs, *(self._inputs(t) for t in imaged)])
            targets = np.concatenate(
                [targets, *(model_targets(t.states, t.next_states) for t in imaged)]
            )
            copies = np.arange(len(images) + 1)[:, None] * n
            hold, train = (hold + copies).reshape(-1), (train + copies).reshape(-1)
        self._in_mean = self._tensor(inputs[train].mean(axis=0))
        self._in_std = self._tensor(np.maximum(inputs[train].std(axis=0), 1e-6))
        self._out_mean = self._tensor(targets[train].mean(axis=0))
        self._out_std = self._tensor(np.maximum(targets[train].std(axis=0), 1e-6))
        x = self.normalize_inputs(self._tensor(inputs))
        y = self.normalize_outputs(self._tensor(targets))
        return _TrainingSet(
            x=x, y=y, train=train, epoch_rows=epoch_rows,
            x_hold=x[hold].expand(self.members, -1, -1),
            y_hold=y[hold].expand(self.members, -1, -1),
        )  # fmt: skip

    def _holdout_scores(self, data: _TrainingSet) -> tuple[float, float]:
        """(MSE, NLL) of the ensemble on the holdout rows."""
        with torch.inference_mode():
            mean, logvar = self.net(data.x_hold)
            return float(((mean - data.y_hold) ** 2).mean()), float(_nll(mean, logvar, data.y_hold))

    def _weights_copy(self) -> dict[str, torch.Tensor]:
        return {k: v.detach().clone() for k, v in self.net.state_dict().items()}

    def _bootstrap(
        self, data: _TrainingSet, rng: np.random.Generator
    ) -> tuple[torch.Tensor, torch.Generator]:
        """Each member's bootstrap resample (members, n train) and the epochs' shuffle stream."""
        bootstrap = torch.as_tensor(
            rng.integers(0, len(data.train), size=(self.members, len(data.train))),
            device=self.device,
        )
        shuffles = torch.Generator(device=self.device).manual_seed(int(rng.integers(2**62)))
        return bootstrap, shuffles

    def _epochs(
        self, data: _TrainingSet, resample: tuple[torch.Tensor, torch.Generator]
    ) -> Iterator[float]:
        """Train one epoch per step, over each member's bootstrap of the training rows
        (``epoch_rows`` of them, shuffled afresh); yields the epoch's mean training NLL."""
        bootstrap, shuffles = resample
        train_index = torch.as_tensor(data.train, device=self.device)
        member = torch.arange(self.members, device=self.device)[:, None]
        batch = min(self.config.batch_size, data.epoch_rows)
        while True:
            keys = torch.rand(bootstrap.shape, generator=shuffles, device=self.device)
            shuffled = bootstrap[member, torch.argsort(keys, dim=1)[:, : data.epoch_rows]]
            total = 0.0
            steps = 0
            for lo in range(0, data.epoch_rows, batch):
                rows = train_index[shuffled[:, lo : lo + batch]]  # (members, b)
                mean, logvar = self.net(data.x[rows])
                loss = _nll(mean, logvar, data.y[rows])
                loss_total = (
                    loss
                    + 0.01 * (self.net.max_logvar.sum() - self.net.min_logvar.sum()) / OUTPUT_DIM
                )
                self.optimizer.zero_grad(set_to_none=True)
                loss_total.backward()
                self.optimizer.step()
                total += loss.item()
                steps += 1
            yield total / steps

    # -- imagination ---------------------------------------------------------------------------

    def rollout(
        self,
        start_states: np.ndarray,
        genotypes: np.ndarray,
        *,
        keep_trajectories: bool = False,
        predictive: bool = False,
    ) -> Rollout:
        """Imagine one execution of each genotype from its start state (or a shared one).

        ``start_states``: (37,) shared by all, or (n, 37); ``genotypes``: (n, 24). Positions
        are in the frame of the start pose, so the descriptor is directly the final (x, y).
        ``predictive``: also the predictive spread of the end point (``end_std_m``), at the
        cost of the variance head (about 6 % more arithmetic).
        """
        actions = step_actions(
            genotypes, self.controller, control_hz=self.control_hz,
            step_hz=self.config.step_hz, steps=self.steps,
        )  # fmt: skip
        n = actions.shape[0]
        starts = np.broadcast_to(np.asarray(start_states, dtype=np.float64), (n, STATE_DIM))
        _, invariant = split_state(starts)
        E = self.members
        with torch.inference_mode():
            inv = self._tensor(invariant).expand(E, -1, -1).clone()
            act = self._tensor(actions)  # (n, steps, 24)
            x = torch.zeros(E, n, device=self.device)
            y = torch.zeros(E, n, device=self.device)
            yaw = torch.zeros(E, n, device=self.device)
            trajectory = [torch.stack([x, y, yaw], dim=-1)] if keep_trajectories else None
            in_mean, in_std = self._in_mean, self._in_std
            max_tilt = _tilt(inv.mean(dim=0))
            noise_var = torch.zeros(E, n, device=self.device) if predictive else None
            out_var = self._out_std[:2] ** 2
            for k in range(self.steps):
                features = torch.cat([inv, act[:, k].expand(E, -1, -1)], dim=-1)
                x_in = (features - in_mean) / in_std
                if noise_var is None:
                    delta = self.denormalize_outputs(self.net.mean_only(x_in))
                else:
                    mean, logvar = self.net(x_in)
                    delta = self.denormalize_outputs(mean)
                    # var(dx) + var(dy) in metres: rotation-invariant, so no heading needed.
                    noise_var = noise_var + (torch.exp(logvar[..., :2]) * out_var).sum(dim=-1)
                c, s = torch.cos(yaw), torch.sin(yaw)
                x = x + c * delta[..., 0] - s * delta[..., 1]
                y = y + s * delta[..., 0] + c * delta[..., 1]
                yaw = yaw + delta[..., 2]
                inv = inv + delta[..., 3:]
                max_tilt = torch.maximum(max_tilt, _tilt(inv.mean(dim=0)))
                if trajectory is not None:
                    trajectory.append(torch.stack([x, y, yaw], dim=-1))
            members_xy = torch.stack([x, y], dim=-1).double()  # (E, n, 2)
            mean_xy = members_xy.mean(dim=0)
            spread = ((members_xy - mean_xy) ** 2).sum(dim=-1).mean(dim=0).sqrt()
            mean_yaw = torch.atan2(torch.sin(yaw.double()).mean(0), torch.cos(yaw.double()).mean(0))
            end_std = None
            if noise_var is not None:
                end_std = (spread**2 + noise_var.double().mean(dim=0)).sqrt().cpu().numpy()
        descriptors = mean_xy.cpu().numpy()
        fitness = arc_fitness_batch(descriptors[:, 0], descriptors[:, 1], mean_yaw.cpu().numpy())
        return Rollout(
            descriptors=descriptors,
            fitness=fitness,
            heading_change=mean_yaw.cpu().numpy(),
            disagreement=spread.cpu().numpy(),
            member_descriptors=members_xy.cpu().numpy(),
            trajectories=(
                torch.stack(trajectory, dim=2).double().cpu().numpy() if trajectory else None
            ),
            max_tilt_rad=max_tilt.double().cpu().numpy(),
            end_std_m=end_std,
        )

    # -- persistence ---------------------------------------------------------------------------

    def _architecture(self) -> list[int]:
        """(members, inputs, units, layers, outputs): what saved weights must match."""
        c = self.config
        return [self.members, INPUT_DIM, c.hidden_units, c.hidden_layers, OUTPUT_DIM]

    def to_bytes(self, *, include_optimizer: bool = True) -> bytes:
        """Weights, normalisers (and Adam state) as safetensors bytes."""
        tensors = {
            f"net.{k}": v.detach().cpu().contiguous() for k, v in self.net.state_dict().items()
        }
        tensors |= {
            "norm.in_mean": self._in_mean.cpu(), "norm.in_std": self._in_std.cpu(),
            "norm.out_mean": self._out_mean.cpu(), "norm.out_std": self._out_std.cpu(),
        }  # fmt: skip
        optim_meta: dict[str, object] = {}
        if include_optimizer:
            state = self.optimizer.state_dict()
            for pid, slots in state["state"].items():
                for name, value in slots.items():
                    tensors[f"optim.{pid}.{name}"] = (
                        torch.as_tensor(value).detach().cpu().contiguous()
                    )
            optim_meta = {"param_groups": state["param_groups"]}
        metadata = {
            "format": _FORMAT,
            "version": str(self.version),
            "trained_on": str(self.trained_on),
            "shape": json.dumps(self._architecture()),
            "optimizer": json.dumps(optim_meta),
        }
        return safetensors.torch.save(tensors, metadata=metadata)

    def load_bytes(self, data: bytes) -> None:
        """Restore what :meth:`to_bytes` saved; refuses weights of another shape or format."""
        try:
            tensors = safetensors.torch.load(data)
            metadata = _safetensors_metadata(data)
        except Exception as err:  # safetensors raises several types for corrupt input
            raise ValueError(f"model weights: not a readable safetensors blob ({err})") from None
        if metadata.get("format") != _FORMAT:
            raise ValueError(
                f"model weights: format {metadata.get('format')!r}, expected {_FORMAT!r}"
            )
        shape = self._architecture()
        if json.loads(metadata.get("shape", "null")) != shape:
            raise ValueError(
                f"model weights: shape {metadata.get('shape')} (members, in, units, layers, out) "
                f"does not match this model's {shape}"
            )
        net_state = {k[4:]: v for k, v in tensors.items() if k.startswith("net.")}
        self.net.load_state_dict({k: v.to(self.device) for k, v in net_state.items()})
        self._in_mean = tensors["norm.in_mean"].to(self.device)
        self._in_std = tensors["norm.in_std"].to(self.device)
        self._out_mean = tensors["norm.out_mean"].to(self.device)
        self._out_std = tensors["norm.out_std"].to(self.device)
        optim_meta = json.loads(metadata.get("optimizer", "{}"))
        if optim_meta:
            slots: dict[int, dict[str, torch.Tensor]] = {}
            for key, value in tensors.items():
                if key.startswith("optim."):
                    _, pid, name = key.split(".", 2)
                    slots.setdefault(int(pid), {})[name] = value.to(self.device)
            self.optimizer.load_state_dict(
                {"state": slots, "param_groups": optim_meta["param_groups"]}
            )
        self.version = int(metadata["version"])
        self.trained_on = int(metadata["trained_on"])


def _safetensors_metadata(data: bytes) -> Mapping[str, str]:
    """The ``__metadata__`` of a safetensors blob (its JSON header)."""
    header_size = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + header_size])
    return header.get("__metadata__", {})
