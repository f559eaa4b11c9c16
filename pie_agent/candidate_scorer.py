"""A learned re-ranker of PIE's candidates - not in the paper (the scoring idea of Hydra-MDP-style NAVSIM planners).

PIE's diffusion head proposes K candidates and its classifier, trained to find the one nearest the expert, picks
one. :mod:`pie_agent.candidate_selection` shows that the best of the K would score far higher than the pick. This
module learns to pick by the *driving score* instead: each candidate gets a few features computed from the
network's own outputs and inputs only (head score, the BEV head's drivable check and the margin to its road edge,
progress, speed / acceleration / jerk / yaw rate against the ego status, clearance to the predicted agents moved at
their predicted velocity and to the current LiDAR returns, :mod:`pie_agent.lidar_clearance`, optionally also to the
returns an earlier frame shows static / moving, :mod:`pie_agent.lidar_motion`), and a small MLP is trained on
training scenes, where every candidate was scored by the PDM scorer, with a listwise loss:
cross-entropy between softmax over the K predicted values and softmax(EPDMS / temperature). Optionally the
same MLP also predicts each EPDMS sub-score (:data:`SUBSCORE_NAMES`, binary cross-entropy; Hydra-MDP's targets),
and may rank by the EPDMS those predictions compose to (:func:`composed_epdms`); :func:`fit_ensemble` fits several
seeds that rank together (:class:`ScorerEnsemble`, one file). At inference it needs no
privileged input. Features: :data:`FEATURE_NAMES` (:data:`MOTION_FEATURE_NAMES` with the motion LiDAR); shapes in
each docstring.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, Mapping, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from navsim_ext.pdm.config import PDMScorerConfig
from pie_agent.agent_clearance import agent_clearance, clearance_columns
from pie_agent.candidate_comfort import COMFORT_FEATURE_NAMES, comfort_features
from pie_agent.lidar_clearance import CLEARANCE_CAP, LIDAR_BLOCKED, footprint_grid, lidar_clearance, return_distance
from pie_agent.lidar_motion import MOTION_NAMES, motion_features
from pie_agent.model.drivable_check import (EDGE_CAP, drivable_margin, drivable_probability, edge_distance,
                                           off_drivable_counts, sample_bev)
from pie_agent.tracked_path import TRACKED_FEATURE_NAMES, simulate_batch, tracked_features

SUMMARY_NAMES = ("score", "score_minus_best", "off_drivable", "progress", "progress_vs_best", "speed_jump",
                 "max_accel", "max_jerk", "max_yaw_rate", "final_lateral", "min_clearance", "overlap_steps",
                 "distance_to_best", "agreement", "lidar_min_clearance", "lidar_blocked_steps", "edge_min_margin")
NUM_POSES = 8
PROFILE_NAMES = tuple(f"{name}_{i}" for name in ("x", "y", "heading", "drivable", "clearance", "lidar", "edge")
                      for i in range(NUM_POSES))
STATUS_NAMES = ("command_left", "command_straight", "command_right", "command_unknown", "vx", "vy", "ax", "ay")
FEATURE_NAMES = SUMMARY_NAMES + PROFILE_NAMES + STATUS_NAMES
# with an earlier LiDAR frame (PIEConfig.motion_lidar_frames_back > 0): clearances to static / moving returns appended
MOTION_FEATURE_NAMES = FEATURE_NAMES + MOTION_NAMES
# with the ego history: the tracked path's columns (pie_agent.tracked_path), then each candidate's exact HC
# verdicts last (pie_agent.candidate_comfort; gate_on_comfort reads them from the end)
EGO_HISTORY_NAMES = TRACKED_FEATURE_NAMES + COMFORT_FEATURE_NAMES
LAYOUTS = (FEATURE_NAMES, MOTION_FEATURE_NAMES, FEATURE_NAMES + EGO_HISTORY_NAMES,
           MOTION_FEATURE_NAMES + EGO_HISTORY_NAMES)
# the per-candidate sub-scores of the v2 per-token CSV (navsim_ext.evaluation.results.V2_SUBSCORES): the four
# multiplicative ones, then the weighted EP, TTC, LK, HC; EC compares two frames, not one candidate, so it is left out
SUBSCORE_NAMES = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                  "traffic_light_compliance", "ego_progress", "time_to_collision_within_bound", "lane_keeping",
                  "history_comfort")
SELECTIONS = ("listwise", "subscores", "sum")
EPOCH_SELECTIONS = ("pick", "loss", "last")  # fit_scorer: which epoch's weights a fit returns
DT = 0.5  # seconds between the candidates' poses (NAVSIM: 8 poses over 4 s)


def feature_layout(num_features: int) -> Tuple[str, ...]:
    """The feature names of a scorer reading ``num_features`` inputs, one of :data:`LAYOUTS` (the widths differ):
    :data:`FEATURE_NAMES`, optionally followed by :data:`MOTION_NAMES` and then by :data:`EGO_HISTORY_NAMES`
    (tracked path, then history comfort); ValueError for any other width."""
    for names in LAYOUTS:
        if num_features == len(names):
            return names
    raise ValueError(f"candidate scorer: {num_features} features, this version computes "
                     f"{' / '.join(str(len(names)) for names in LAYOUTS)} (current LiDAR; + motion LiDAR; + ego "
                     "history (tracked path, comfort); + both)")


def _layout(scorer: nn.Module) -> Tuple[str, ...]:
    member = scorer.members[0] if isinstance(scorer, ScorerEnsemble) else scorer
    return feature_layout(member.net[0].in_features)


def reads_motion(scorer: nn.Module) -> bool:
    """Whether a :class:`CandidateScorer` / :class:`ScorerEnsemble` reads :data:`MOTION_NAMES` (so it needs
    ``PIEConfig.motion_lidar_frames_back`` > 0)."""
    return MOTION_NAMES[0] in _layout(scorer)


def reads_comfort(scorer: nn.Module) -> bool:
    """Whether a scorer reads :data:`COMFORT_FEATURE_NAMES` (so it needs the ego history feature)."""
    return COMFORT_FEATURE_NAMES[0] in _layout(scorer)


def candidate_features(pred: Mapping[str, torch.Tensor], status: torch.Tensor, lidar: torch.Tensor,
                       bev_radius: float, threshold: float = 0.5, agent_threshold: float = 0.5,
                       previous_lidar: Optional[torch.Tensor] = None,
                       ego_history: Optional[torch.Tensor] = None,
                       simulated: Optional[np.ndarray] = None) -> torch.Tensor:
    """Batched PIE predictions and inputs -> (B, K, len(FEATURE_NAMES)) float32 features, each roughly in [-3, 3]:
    the :data:`SUMMARY_NAMES` of each candidate, its per-pose profile (:data:`PROFILE_NAMES`: position, heading, the
    BEV head's drivable probability under the pose, clearance to the predicted agents and to the current LiDAR
    returns) and the ego status; with ``previous_lidar`` (B, 1, R, R), an earlier frame's histogram in the current
    ego frame, (B, K, len(MOTION_FEATURE_NAMES)): the :mod:`pie_agent.lidar_motion` features appended; with
    ``ego_history`` (B, H, 7), :data:`pie_agent.candidate_comfort.EGO_HISTORY_KEY`, :data:`EGO_HISTORY_NAMES` last:
    the tracked path's :data:`pie_agent.tracked_path.TRACKED_FEATURE_NAMES`, then the seven
    :data:`COMFORT_FEATURE_NAMES` (one LQR + bicycle simulation of the candidates serves both; ``simulated``: the
    caller's :func:`pie_agent.tracked_path.simulate_batch` of the same candidates and history, if it has one).

    pred: ``trajectory_candidates`` (B, K, P, 3), ``trajectory_scores`` (B, K), ``bev_semantic_map`` (B, C, H, W),
    ``agent_states`` (B, N, 5), ``agent_labels`` (B, N) logits, optional ``agent_velocities`` (B, N, 2); status
    (B, 8) = command one-hot (4), velocity (2), acceleration (2) and lidar (B, 1, R, R) as the feature builder
    writes them.
    """
    poses = pred["trajectory_candidates"].float()
    scores = pred["trajectory_scores"].float()
    b, k, p = poses.shape[:3]
    if p != NUM_POSES:
        raise ValueError(f"candidate_features: candidates have {p} poses, the features are laid out for {NUM_POSES}")
    off = off_drivable_counts(poses, pred["bev_semantic_map"], bev_radius, threshold).float() / (5 * p)
    steps = torch.cat([poses[..., :1, :2], poses[..., 1:, :2] - poses[..., :-1, :2]], dim=2)  # from the origin
    speed = steps.norm(dim=-1) / DT  # (B, K, P)
    ego_speed = status[:, 4:6].float().norm(dim=-1)[:, None, None].expand(b, k, 1)
    accel = torch.diff(torch.cat([ego_speed, speed], dim=-1), dim=-1) / DT
    jerk = torch.diff(accel, dim=-1) / DT
    heading = torch.cat([torch.zeros_like(poses[..., :1, 2]), poses[..., 2]], dim=-1)
    yaw_rate = torch.atan2(torch.sin(torch.diff(heading, dim=-1)), torch.cos(torch.diff(heading, dim=-1))) / DT
    progress = steps.norm(dim=-1).sum(dim=-1)  # path length (B, K)
    per_pose_clearance = agent_clearance(poses, pred, agent_threshold, DT)  # (B, K, P)
    min_clearance, overlap_share, pose_clearance = clearance_columns(per_pose_clearance)
    lidar_distance = return_distance(lidar, bev_radius)  # distance maps: computed once, read along poses and path
    edge_map = edge_distance(pred["bev_semantic_map"], bev_radius, threshold, EDGE_CAP)
    to_returns = lidar_clearance(lidar, poses, bev_radius, distance=lidar_distance)  # (B, K, P) m, <= CLEARANCE_CAP
    edge = drivable_margin(pred["bev_semantic_map"], footprint_grid(poses).reshape(b, -1, 2), bev_radius, threshold,
                           EDGE_CAP, edge_map).reshape(b, k, p, -1).amin(dim=-1)  # (B, K, P) m to the predicted edge
    # agreement with the other modes: mean waypoint distance to the best-scoring one and to all, weighted by score
    spread = (poses[:, :, None, :, :2] - poses[:, None, :, :, :2]).norm(dim=-1).mean(dim=-1)  # (B, K, K)
    best = scores.argmax(dim=-1)
    to_best = spread[torch.arange(b), :, best]  # (B, K)
    agreement = (spread * scores.softmax(dim=-1)[:, None, :]).sum(dim=-1)
    summary = [scores, scores - scores.max(dim=-1, keepdim=True).values, off, progress / 40.0,
               progress / progress.max(dim=-1, keepdim=True).values.clamp(min=1.0),
               (speed[..., 0] - ego_speed[..., 0]) / 5.0, accel.abs().amax(dim=-1) / 5.0,
               jerk.abs().amax(dim=-1) / 10.0, yaw_rate.abs().amax(dim=-1), poses[..., -1, 1] / 10.0,
               min_clearance, overlap_share, to_best / 10.0, agreement / 10.0,
               to_returns.amin(dim=-1) / CLEARANCE_CAP, (to_returns < LIDAR_BLOCKED).float().sum(dim=-1) / p,
               edge.amin(dim=-1) / EDGE_CAP]
    drivable, inside = sample_bev(drivable_probability(pred["bev_semantic_map"]), poses[..., :2].reshape(b, k * p, 2),
                                  bev_radius)
    drivable = torch.where(inside, drivable, torch.ones_like(drivable)).reshape(b, k, p)  # unknown: not held against
    profile = [poses[..., 0] / 40.0, poses[..., 1] / 10.0, poses[..., 2], drivable,
               pose_clearance, to_returns / CLEARANCE_CAP, edge / EDGE_CAP]
    status = status.float()
    context = torch.cat([status[:, :4], status[:, 4:6] / 10.0, status[:, 6:8] / 5.0], dim=-1)[:, None].expand(b, k, 8)
    features = torch.cat([torch.stack(summary, dim=-1), *profile, context], dim=-1).float()
    if previous_lidar is not None:
        features = torch.cat([features, motion_features(lidar, previous_lidar.to(lidar.device), poses, bev_radius)],
                             dim=-1)
    if ego_history is not None:  # one simulation of the candidates serves both groups
        simulated = simulate_batch(poses, ego_history) if simulated is None else simulated
        tracked = tracked_features(simulated, poses, pred, lidar, bev_radius, threshold, agent_threshold,
                                   lidar_distance=lidar_distance, edge_distance=edge_map)
        comfort = comfort_features(poses, ego_history, simulated=simulated)
        features = torch.cat([features, tracked.to(features.device), comfort.to(features.device)], dim=-1)
    return features


def composed_epdms(probabilities: torch.Tensor) -> torch.Tensor:
    """(..., len(SUBSCORE_NAMES)) sub-scores in [0, 1] -> (...) EPDMS as the v2 scorer composes them: the product
    of NC, DAC, DDC, TLC times the weighted mean of EP, TTC, LK, HC and EC, EC taken as 1 (NAVSIM's weights)."""
    weights = torch.as_tensor(PDMScorerConfig().weighted_metrics_array, dtype=probabilities.dtype,
                              device=probabilities.device)  # [EP, TTC, LK, HC, EC]
    weighted = (probabilities[..., 4:8] * weights[:4]).sum(dim=-1) + weights[4]
    return probabilities[..., :4].prod(dim=-1) * weighted / weights.sum()


class CandidateScorer(nn.Module):
    """(..., F) candidate features -> (...) preference logits; higher = expected to drive better.

    With ``num_subscores`` > 0 the last layer also predicts each of :data:`SUBSCORE_NAMES` (logits,
    :meth:`outputs`), and ``selection`` says what the preference is: the listwise logit (``listwise``), the log
    of :func:`composed_epdms` of the predicted sub-scores (``subscores``) or the two added (``sum``).
    """

    def __init__(self, num_features: int = len(FEATURE_NAMES), hidden: int = 64, num_subscores: int = 0,
                 selection: str = "listwise"):
        super().__init__()
        if num_subscores not in (0, len(SUBSCORE_NAMES)):
            raise ValueError(f"CandidateScorer: num_subscores {num_subscores}: 0 or {len(SUBSCORE_NAMES)}")
        if selection not in SELECTIONS or (selection != "listwise" and not num_subscores):
            raise ValueError(f"CandidateScorer: selection {selection!r}: one of {SELECTIONS}, and other than "
                             "'listwise' only with sub-score heads")
        self.num_subscores, self.selection = num_subscores, selection
        self.net = nn.Sequential(nn.Linear(num_features, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, 1 + num_subscores))

    def outputs(self, features: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """(..., F) -> listwise logits (...) and sub-score logits (..., num_subscores)."""
        out = self.net(features)
        return out[..., 0], out[..., 1:]

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        listwise, subscores = self.outputs(features)
        if self.selection == "listwise":
            return listwise
        composed = torch.log(composed_epdms(subscores.sigmoid()).clamp(min=1e-6))
        return composed if self.selection == "subscores" else listwise + composed


class ScorerEnsemble(nn.Module):
    """Several :class:`CandidateScorer` fits (other seeds) ranking together: (..., K, F) features -> (..., K) the
    mean over members of each one's log-softmax over the K candidates - a distribution over the scene's candidates,
    so no member outweighs the others by the scale of its logits. Members share layout and ``selection``."""

    def __init__(self, members: Sequence[CandidateScorer]):
        super().__init__()
        if not members:
            raise ValueError("ScorerEnsemble: no members")
        layouts = {(m.net[0].in_features, m.net[0].out_features, m.num_subscores, m.selection) for m in members}
        if len(layouts) > 1:
            raise ValueError(f"ScorerEnsemble: members differ in (features, hidden, sub-scores, selection): {layouts}")
        self.members = nn.ModuleList(members)
        self.num_subscores, self.selection = members[0].num_subscores, members[0].selection

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return torch.stack([member(features).log_softmax(dim=-1) for member in self.members]).mean(dim=0)


@dataclass
class ScorerFit:
    scorer: nn.Module  # CandidateScorer, or ScorerEnsemble from fit_ensemble
    history: Dict[str, list]


def listwise_loss(logits: torch.Tensor, epdms: torch.Tensor, temperature: float) -> torch.Tensor:
    """Cross-entropy of softmax(logits) (B, K) against softmax(epdms / temperature) (B, K): the best candidates
    of each scene get the mass, whatever the absolute level of its scores."""
    target = F.softmax(epdms / temperature, dim=-1)
    return -(target * F.log_softmax(logits, dim=-1)).sum(dim=-1).mean()


def subscore_loss(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy of sub-score logits against (..., M) targets in [0, 1] (soft: DDC 0.5, EP in
    between); NaN targets (a metric that does not apply) are left out."""
    known = torch.isfinite(targets)
    if not known.any():
        return logits.sum() * 0.0
    return F.binary_cross_entropy_with_logits(logits[known], targets[known].clamp(0.0, 1.0))


def fit_scorer(features: np.ndarray, epdms: np.ndarray, epochs: int = 300, lr: float = 3e-3,
               temperature: float = 0.5, weight_decay: float = 1e-4, seed: int = 0,
               val_fraction: float = 0.1, subscores: Optional[np.ndarray] = None, subscore_weight: float = 1.0,
               selection: str = "listwise", hidden: int = 64, epoch_selection: str = "pick") -> ScorerFit:
    """Train a :class:`CandidateScorer` full-batch on (N, K, F) features and (N, K) EPDMS in [0, 1]; with
    ``subscores`` (N, K, len(SUBSCORE_NAMES)) also its sub-score heads (:func:`subscore_loss` times
    ``subscore_weight`` added to the listwise loss), ranking by ``selection``. ``epoch_selection`` (one of
    :data:`EPOCH_SELECTIONS`) says which epoch's weights are returned: ``pick`` / ``loss`` hold out the last
    ``val_fraction`` of the scenes and keep the epoch of the best held-out pick EPDMS / the lowest held-out
    listwise loss (smoother than a pick count over a hundred scenes); ``last`` fits on every scene and keeps the
    last epoch. ``history`` holds per-epoch train loss and, with a held-out part, the EPDMS (percent) of the
    scorer's pick and the listwise loss on it."""
    if epoch_selection not in EPOCH_SELECTIONS:
        raise ValueError(f"fit_scorer: epoch_selection {epoch_selection!r}: one of {EPOCH_SELECTIONS}")
    features, epdms = np.asarray(features, dtype=np.float32), np.asarray(epdms, dtype=np.float32)
    if features.ndim != 3 or epdms.shape != features.shape[:2] or not len(epdms):
        raise ValueError(f"fit_scorer: features {features.shape} must be (N, K, F) with epdms (N, K), N > 0")
    if not (np.isfinite(features).all() and np.isfinite(epdms).all()):
        raise ValueError("fit_scorer: features / EPDMS contain NaN or inf")
    if subscores is not None:
        subscores = np.asarray(subscores, dtype=np.float32)
        if subscores.shape != (*epdms.shape, len(SUBSCORE_NAMES)):
            raise ValueError(f"fit_scorer: subscores {subscores.shape} must be (N, K, {len(SUBSCORE_NAMES)}) "
                             f"with epdms {epdms.shape}")
    torch.manual_seed(seed)
    held_out = epoch_selection != "last" and len(epdms) > 1
    n_val = max(1, int(round(val_fraction * len(epdms)))) if held_out else 0
    n_train = len(epdms) - n_val
    x, y = torch.from_numpy(features), torch.from_numpy(epdms)
    sub = None if subscores is None else torch.from_numpy(subscores)[:n_train]
    scorer = CandidateScorer(features.shape[-1], hidden, 0 if subscores is None else len(SUBSCORE_NAMES), selection)
    optimizer = torch.optim.AdamW(scorer.parameters(), lr=lr, weight_decay=weight_decay)
    history: Dict[str, list] = {"train_loss": [], "val_pick_epdms": [], "val_loss": []}
    best: Optional[Tuple[float, dict]] = None
    for _ in range(epochs):
        scorer.train()
        listwise, sub_logits = scorer.outputs(x[:n_train])
        loss = listwise_loss(listwise, y[:n_train], temperature)
        if sub is not None:
            loss = loss + subscore_weight * subscore_loss(sub_logits, sub)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        history["train_loss"].append(round(float(loss.detach()), 5))
        if n_val:
            value = pick_epdms(scorer, features[n_train:], epdms[n_train:])
            with torch.no_grad():
                val_loss = float(listwise_loss(scorer.eval().outputs(x[n_train:])[0], y[n_train:], temperature))
            history["val_pick_epdms"].append(value)
            history["val_loss"].append(round(val_loss, 5))
            merit = value if epoch_selection == "pick" else -val_loss
            if best is None or merit >= best[0]:  # ties: the later, longer-trained epoch
                best = (merit, {k: v.clone() for k, v in scorer.state_dict().items()})
    if best is not None:
        scorer.load_state_dict(best[1])
    return ScorerFit(scorer.eval(), history)


def fit_ensemble(features: np.ndarray, epdms: np.ndarray, members: int = 3, seed: int = 0,
                 **options) -> ScorerFit:
    """``members`` :func:`fit_scorer` fits with seeds ``seed``, ``seed + 1``, ... (other initialisations; the same
    data and held-out tenth) as one :class:`ScorerEnsemble`; ``history`` holds each member's, under
    ``members``. ``options``: those of :func:`fit_scorer`."""
    if members < 1:
        raise ValueError(f"fit_ensemble: members {members}, need >= 1")
    fits = [fit_scorer(features, epdms, seed=seed + i, **options) for i in range(members)]
    return ScorerFit(ScorerEnsemble([fit.scorer for fit in fits]).eval(),
                     {"members": [fit.history for fit in fits],
                      "val_pick_epdms": [max(fit.history["val_pick_epdms"], default=None) for fit in fits]})


def save_scorer(scorer: nn.Module, path, **metadata) -> str:
    """Write a fitted :class:`CandidateScorer` or :class:`ScorerEnsemble` with the feature layout it expects
    (:func:`feature_layout`), its sub-score heads and selection, and free-form ``metadata``."""
    members = list(scorer.members) if isinstance(scorer, ScorerEnsemble) else [scorer]
    hidden = members[0].net[0].out_features
    weights = {"members": [m.state_dict() for m in members]} if isinstance(scorer, ScorerEnsemble) else \
        {"state_dict": scorer.state_dict()}
    torch.save({**weights, "feature_names": list(feature_layout(members[0].net[0].in_features)), "hidden": hidden,
                "subscore_names": list(SUBSCORE_NAMES[:scorer.num_subscores]), "selection": scorer.selection,
                "metadata": metadata}, str(path))
    return str(path)


def load_scorer(path) -> nn.Module:
    """Read a file of :func:`save_scorer` (a :class:`CandidateScorer` or a :class:`ScorerEnsemble`); ValueError
    naming the file when it is not one or was trained on another feature layout than this version computes."""
    try:
        saved = torch.load(str(path), map_location="cpu", weights_only=True)  # tensors, lists and numbers only
    except FileNotFoundError:
        raise FileNotFoundError(f"candidate scorer file {path} does not exist") from None
    except Exception as error:  # not a torch file, or one holding more than tensors and plain values
        raise ValueError(f"candidate scorer file {path}: cannot be read ({type(error).__name__}: {error})") from None
    if not isinstance(saved, dict) or not ("state_dict" in saved or "members" in saved) or \
            "feature_names" not in saved:
        raise ValueError(f"candidate scorer file {path}: not written by pie_agent.candidate_scorer.save_scorer")
    names = list(saved["feature_names"])
    if names not in [list(layout) for layout in LAYOUTS]:
        raise ValueError(f"candidate scorer file {path} was trained on {len(names)} features {names[:3]}..., this "
                         f"version computes {len(FEATURE_NAMES)} {list(FEATURE_NAMES[:3])}... (or "
                         f"{', '.join(str(len(layout)) for layout in LAYOUTS[1:])} with the motion LiDAR / ego history "
                         "features): refit it")
    subscores = list(saved.get("subscore_names", []))
    if subscores and subscores != list(SUBSCORE_NAMES):
        raise ValueError(f"candidate scorer file {path} predicts sub-scores {subscores}, this version knows "
                         f"{list(SUBSCORE_NAMES)}: refit it")
    members = []
    for state in saved.get("members") or [saved["state_dict"]]:
        member = CandidateScorer(len(names), int(saved.get("hidden", 64)), len(subscores),
                                 str(saved.get("selection", "listwise")))
        member.load_state_dict(state)
        members.append(member.eval())
    return (ScorerEnsemble(members) if "members" in saved else members[0]).eval()


@torch.no_grad()
def choose(scorer: nn.Module, features: np.ndarray, hc_gate: bool = False) -> np.ndarray:
    """(N, K, F) features -> (N,) index of the candidate the scorer ranks first; with ``hc_gate`` (a comfort layout
    only) first among those that pass history comfort (:func:`pie_agent.candidate_comfort.gate_on_comfort`)."""
    scores = scorer.eval()(torch.as_tensor(features, dtype=torch.float32))
    if hc_gate:
        if not reads_comfort(scorer):
            raise ValueError(f"choose: hc_gate needs a scorer with the comfort columns, this one reads "
                             f"{len(_layout(scorer))} features")
        from pie_agent.candidate_comfort import gate_on_comfort

        scores = gate_on_comfort(scores, torch.as_tensor(features, dtype=torch.float32))
    return scores.argmax(dim=-1).numpy()


@torch.no_grad()
def pick_epdms(scorer: nn.Module, features: np.ndarray, epdms: np.ndarray) -> float:
    """Mean EPDMS (percent) of the candidate the scorer ranks first, (N, K, F) features and (N, K) EPDMS."""
    chosen = choose(scorer, features)
    return round(100.0 * float(np.asarray(epdms)[np.arange(len(chosen)), chosen].mean()), 2)


def cross_validated_pick_epdms(epdms: np.ndarray, fit_and_choose: Callable[[np.ndarray, np.ndarray], np.ndarray],
                               folds: int = 5, seed: int = 0) -> float:
    """K-fold estimate of how a fit picks on scenes it has not seen: (N, K) EPDMS; ``fit_and_choose(fit_rows,
    held_rows)`` fits on the scenes ``fit_rows`` and returns the candidate it picks in each of ``held_rows``. Every
    scene is scored once, by the fit that left it out; mean EPDMS in percent. The folds are a permutation of the
    scenes by ``seed`` split in ``folds`` parts (at least 2, at most N)."""
    n = len(epdms)
    if not 2 <= folds <= n:
        raise ValueError(f"cross_validated_pick_epdms: {folds} folds for {n} scenes: need 2 <= folds <= scenes")
    held = []
    for fold in np.array_split(np.random.default_rng(seed).permutation(n), folds):
        chosen = np.asarray(fit_and_choose(np.setdiff1d(np.arange(n), fold), fold))
        held.append(np.asarray(epdms)[fold, chosen])
    return round(100.0 * float(np.concatenate(held).mean()), 2)


__all__ = ["SUMMARY_NAMES", "PROFILE_NAMES", "STATUS_NAMES", "FEATURE_NAMES", "MOTION_FEATURE_NAMES",
           "EGO_HISTORY_NAMES", "LAYOUTS", "feature_layout", "reads_motion", "reads_comfort",
           "SUBSCORE_NAMES", "SELECTIONS", "EPOCH_SELECTIONS", "candidate_features", "composed_epdms", "CandidateScorer",
           "ScorerEnsemble", "listwise_loss", "subscore_loss", "fit_scorer", "fit_ensemble", "choose", "pick_epdms", "cross_validated_pick_epdms",
           "ScorerFit", "save_scorer", "load_scorer"]
