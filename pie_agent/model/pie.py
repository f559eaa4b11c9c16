"""PIEModel: the whole PIE planner (paper Fig. 1) -- backbone with BDM fusion, RED decoder, perception and
auxiliary heads, action-driven anchor selection, Action-Motion Interaction and the truncated-diffusion head.

``forward(features, targets=None)`` works with a stock NAVSIM Lightning module (features only): the diffusion
noise does not depend on the targets, so it is drawn here and every layer's output is returned for the loss.
"""
from __future__ import annotations

from typing import Any, Dict, Optional, Union

import torch
import torch.nn.functional as F
from torch import nn

from pie_agent.config import PIEConfig
from pie_agent.model.ami import ActionMotionInteraction
from pie_agent.model.anchors import AnchorBank, command_to_action, load_anchor_sets
from pie_agent.features import HISTORY_INTERVAL_S, LIDAR_BANDS_KEY, PREVIOUS_LIDAR_KEY, VELOCITY_LIDAR_KEY
from pie_agent.ground_projection import GROUND_CHANNELS, GROUND_KEY
from pie_agent.model.backbone import TransfuserBackbone
from pie_agent.model.dense_agent_head import DenseAgentHead
from pie_agent.model.diffusion_head import TruncatedDiffusionHead
from pie_agent.model.drivable_check import off_drivable_counts, select_on_drivable
from pie_agent.model.heads import ActionHead, AgentHead, BEVSemanticHead, VelocityHead
from pie_agent.model.mlp_head import TrajectoryMLPHead
from pie_agent.model.moe import moe_aux_loss
from pie_agent.model.red import PlanningDecoder

FEATURE_KEYS = ("camera_feature", "lidar_feature", "status_feature")


def float32(head: nn.Module, x: torch.Tensor):
    """``head(x)`` in float32 even under autocast (trainer precision=bf16-mixed): bf16 keeps 8 mantissa bits,
    i.e. 0.125 m steps on a box centre at 32 m. Used for the small regression heads; the diffusion head needs
    none, its bf16 outputs are offsets added to float32 waypoints."""
    with torch.autocast(x.device.type, enabled=False):
        return head(x.float())


class PIEModel(nn.Module):
    """features {camera_feature (B,3,H,W), lidar_feature (B,1,R,R), status_feature (B,8)} -> prediction dict."""

    def __init__(self, config: Union[PIEConfig, Dict[str, Any], None] = None) -> None:
        super().__init__()
        if config is None:
            config = PIEConfig.paper()
        elif isinstance(config, dict):  # e.g. a Hydra mapping with an optional "preset" key
            config = PIEConfig.from_dict(config)
        elif not isinstance(config, PIEConfig):
            raise TypeError(f"PIEModel: config must be a PIEConfig or a mapping, got {type(config).__name__}")
        config.validate()
        self.config = config
        d = config.d_model
        self.backbone = TransfuserBackbone(config)
        self.num_bev_tokens = (config.lidar_resolution // 32) ** 2
        self.bev_downscale = nn.Conv2d(self.backbone.fused_channels, d, 1)
        self.status_encoding = nn.Linear(config.status_dim, d)
        self.keyval_embedding = nn.Embedding(self.num_bev_tokens + 1, d)
        # Query layout: [trajectory, (action), agent_1 .. agent_N].
        self.num_planning_queries = 2 if config.use_action_head else 1
        self.query_embedding = nn.Embedding(self.num_planning_queries + config.num_bounding_boxes, d)
        self.decoder = PlanningDecoder(config)
        self.agent_head = AgentHead(d, config.d_ffn, config.bev_radius)
        self.dense_agent_head = DenseAgentHead(
            config.bev_features_channels, config.bev_radius, config.num_bounding_boxes,
            hidden_channels=config.dense_head_channels, convs=config.dense_head_convs,
            suppression_radius_m=config.dense_decode_radius_m) if config.dense_agent_head else None
        self.bev_semantic_head = BEVSemanticHead(config.bev_features_channels, config.num_bev_classes,
                                                 config.bev_semantic_frame, config.bev_semantic_front_crop)
        self.velocity_head = VelocityHead(d, config.d_ffn) if config.use_velocity_head else None
        self.action_head = ActionHead(d, config.d_ffn) if config.use_action_head else None
        self.ami = ActionMotionInteraction(d, config.num_heads, config.ami_shared, config.decoder_dropout) \
            if config.use_ami else None
        if config.diffusion_head:
            # DiffusionDrive's planning BEV: upsampled BEV tokens ++ FPN map -> per-pixel Linear/ReLU/LayerNorm.
            self.bev_proj = nn.Sequential(nn.Linear(d + config.bev_features_channels, d), nn.ReLU(inplace=True),
                                          nn.LayerNorm(d))
            self.anchor_bank = AnchorBank(load_anchor_sets(config.anchor_path, config.use_anchor_selection,
                                                           config.num_anchors, config.num_poses))
            self.trajectory_head: nn.Module = TruncatedDiffusionHead(
                d, config.d_ffn, config.num_heads, config.num_poses, config.diffusion_layers,
                config.num_train_timesteps, config.train_max_timestep, config.inference_start_timestep,
                config.inference_steps, config.inference_step_ratio, config.decoder_dropout, config.bev_radius,
                config.diffusion_dropout)
        else:
            self.trajectory_head = TrajectoryMLPHead(d, config.d_ffn, config.num_poses)
        # A learned re-ranker (not in the paper) is kept out of the module tree: its weights live in their own file,
        # so PIE checkpoints load with or without it.
        self._candidate_scorer = None
        if config.candidate_scorer_path is not None:
            from pie_agent.candidate_scorer import load_scorer, reads_comfort, reads_motion  # lazy: only this needs it

            self.__dict__["_candidate_scorer"] = load_scorer(config.candidate_scorer_path)
            if reads_motion(self._candidate_scorer) and not config.motion_lidar_frames_back:
                raise ValueError(f"candidate scorer file {config.candidate_scorer_path} reads the motion LiDAR "
                                 "features: set PIEConfig.motion_lidar_frames_back to the frames it was fitted with")
            if config.candidate_scorer_hc_gate and not reads_comfort(self._candidate_scorer):
                raise ValueError(f"candidate scorer file {config.candidate_scorer_path} has no history comfort columns: "
                                 "PIEConfig.candidate_scorer_hc_gate needs a scorer fitted with them")

    # ------------------------------------------------------------------ inputs
    def _check_features(self, features: Dict[str, torch.Tensor]) -> None:
        missing = [k for k in FEATURE_KEYS if k not in features]
        if missing:
            raise KeyError(f"PIEModel: feature dict lacks {missing} (has {sorted(features)})")
        c = self.config
        cam, lid, status = (features[k] for k in FEATURE_KEYS)
        if cam.dim() != 4 or cam.shape[1] != 3:
            raise ValueError(f"PIEModel: camera_feature must be (B, 3, H, W), got {tuple(cam.shape)}")
        if tuple(lid.shape[1:]) != (1, c.lidar_resolution, c.lidar_resolution):
            raise ValueError(f"PIEModel: lidar_feature must be (B, 1, {c.lidar_resolution}, {c.lidar_resolution}) "
                             f"(config.lidar_resolution), got {tuple(lid.shape)}")
        if status.dim() != 2 or status.shape[1] != c.status_dim:
            raise ValueError(f"PIEModel: status_feature must be (B, {c.status_dim}), got {tuple(status.shape)}")
        if not (cam.shape[0] == lid.shape[0] == status.shape[0]):
            raise ValueError("PIEModel: camera/lidar/status batch sizes differ: "
                             f"{cam.shape[0]}/{lid.shape[0]}/{status.shape[0]}")
        if c.ground_projection:
            ground = features.get(GROUND_KEY)
            if ground is None:
                raise KeyError(f"PIEModel: config.ground_projection is set but the feature dict lacks {GROUND_KEY!r} "
                               "(a cache written without it? rebuild it with this config's feature builder)")
            expected = (cam.shape[0], GROUND_CHANNELS, c.lidar_resolution, c.lidar_resolution)
            if tuple(ground.shape) != expected:
                raise ValueError(f"PIEModel: {GROUND_KEY} must be {expected}, got {tuple(ground.shape)}")
        if c.earlier_lidar_input:
            earlier = features.get(PREVIOUS_LIDAR_KEY)
            if earlier is None:
                raise KeyError(f"PIEModel: config.earlier_lidar_input={c.earlier_lidar_input} but the feature dict "
                               f"lacks {PREVIOUS_LIDAR_KEY!r} (a cache written without it? rebuild it with this "
                               "config's feature builder)")
            if tuple(earlier.shape) != tuple(lid.shape):
                raise ValueError(f"PIEModel: {PREVIOUS_LIDAR_KEY} must be shaped like lidar_feature "
                                 f"{tuple(lid.shape)}, got {tuple(earlier.shape)}")
        if c.lidar_height_bands:
            bands = features.get(LIDAR_BANDS_KEY)
            expected = (lid.shape[0], c.lidar_band_channels, c.lidar_resolution, c.lidar_resolution)
            if bands is None or tuple(bands.shape) != expected:
                raise ValueError(f"PIEModel: config.lidar_height_bands={c.lidar_height_bands} needs {LIDAR_BANDS_KEY!r} "
                                 f"shaped {expected}, got {None if bands is None else tuple(bands.shape)} (a cache "
                                 "written without it? rebuild it with this config's feature builder)")

    def _planning_bev(self, bev_tokens: torch.Tensor, bev_feature: torch.Tensor) -> torch.Tensor:
        """bev_tokens (B, T, D) on the fused grid + FPN map (B, C, h, w) -> (B, D, h, w)."""
        b, t, d = bev_tokens.shape
        side = int(round(t ** 0.5))
        grid = bev_tokens.transpose(1, 2).reshape(b, d, side, side)
        grid = F.interpolate(grid, size=bev_feature.shape[2:], mode="bilinear", align_corners=False)
        stacked = torch.cat([grid, bev_feature], dim=1).flatten(2).transpose(1, 2)
        return self.bev_proj(stacked).transpose(1, 2).reshape(b, d, *bev_feature.shape[2:])

    def _anchor_action(self, status: torch.Tensor, action_logits: Optional[torch.Tensor]) -> torch.Tensor:
        """Which anchor set each sample diffuses: the GT command in training (when configured and known),
        otherwise the A-Head's argmax (the paper's inference rule)."""
        predicted = action_logits.argmax(-1) if action_logits is not None else torch.ones_like(status[:, 0]).long()
        if self.training and self.config.train_anchor_source == "command":
            command = command_to_action(status)
            return torch.where(command >= 0, command, predicted)
        return predicted

    # ------------------------------------------------------------------ forward
    def forward(self, features: Dict[str, torch.Tensor],
                targets: Optional[Dict[str, torch.Tensor]] = None) -> Dict[str, torch.Tensor]:
        """``targets`` is accepted for DiffusionDrive-style callers and not used (see module docstring)."""
        self._check_features(features)
        camera, lidar, status = (features[k].float() for k in FEATURE_KEYS)
        b = camera.shape[0]
        lidar_input = lidar
        if self.config.ground_projection:  # uint8 colours + visibility -> [0, 1], stacked under the histogram
            lidar_input = torch.cat([lidar, features[GROUND_KEY].float() / 255.0], dim=1)
        if self.config.earlier_lidar_input:  # the earlier frame, in the current ego frame: what moved shows
            lidar_input = torch.cat([lidar_input, features[PREVIOUS_LIDAR_KEY].float()], dim=1)
        if self.config.lidar_height_bands:  # the sweep by height: car-high returns apart from taller ones
            lidar_input = torch.cat([lidar_input, features[LIDAR_BANDS_KEY].float()], dim=1)
        bev_feature, fused = self.backbone(camera, lidar_input)
        bev_tokens = self.bev_downscale(fused).flatten(2).transpose(1, 2)
        if bev_tokens.shape[1] != self.num_bev_tokens:
            raise ValueError(f"PIEModel: backbone produced {bev_tokens.shape[1]} BEV tokens, expected "
                             f"{self.num_bev_tokens}")
        keyval = torch.cat([bev_tokens, self.status_encoding(status).unsqueeze(1)], dim=1)
        keyval = keyval + self.keyval_embedding.weight.unsqueeze(0)
        queries = self.query_embedding.weight.unsqueeze(0).expand(b, -1, -1)
        decoded = self.decoder(queries, keyval)
        return self._heads(decoded, keyval, bev_feature, status, lidar, features)

    def _heads(self, decoded: Dict[str, torch.Tensor], keyval: torch.Tensor, bev_feature: torch.Tensor,
               status: torch.Tensor, lidar: torch.Tensor,
               features: Optional[Dict[str, torch.Tensor]] = None) -> Dict[str, torch.Tensor]:
        """Decoder outputs -> perception, velocity, action and trajectory predictions (the prediction dict);
        ``features``: the input dict, for the re-ranker's optional inputs."""
        c = self.config
        out, n_plan = decoded["output"], self.num_planning_queries
        trajectory_query, agent_features = out[:, :1], out[:, n_plan:]

        pred: Dict[str, torch.Tensor] = dict(float32(self.agent_head, decoded["box_features"][:, n_plan:]))
        pred["bev_semantic_map"] = self.bev_semantic_head(bev_feature)
        if self.dense_agent_head is not None:
            pred.update(float32(self.dense_agent_head, bev_feature))
            if c.dense_velocity_lidar_search_m and not self.training:
                self._measure_dense_velocities(pred, lidar, features or {})
        if self.velocity_head is not None:
            pred["agent_velocities"] = float32(self.velocity_head, agent_features)
        action_logits = None
        if self.action_head is not None:
            action_feature = out[:, 1:2]
            action_logits = float32(self.action_head, action_feature[:, 0])
            pred["action_logits"] = action_logits

        refine = None
        if self.ami is not None:
            def refine(q: torch.Tensor) -> torch.Tensor:
                return self.ami(q, action_feature, agent_features)

        if c.diffusion_head:
            action_index = self._anchor_action(status, action_logits)
            anchors = self.anchor_bank.select(action_index)
            planning_bev = self._planning_bev(keyval[:, :-1], bev_feature)
            pred.update(self.trajectory_head(anchors, planning_bev, agent_features, trajectory_query, refine))
            if c.drivable_check and not self.training:
                self._check_drivable(pred)
            if self._candidate_scorer is not None and not self.training:
                self._rerank(pred, status, lidar, features or {})
            elif c.collision_veto and not self.training:
                self._repick(pred, self._veto(pred, features or {}, pred["trajectory_scores"]).argmax(dim=-1))
            pred["anchors"] = anchors
            pred["anchor_set"] = action_index
        else:
            query = trajectory_query if refine is None else refine(trajectory_query)
            pred["trajectory"] = float32(self.trajectory_head, query[:, 0])
        pred["moe_aux_loss"] = moe_aux_loss(self.decoder).float().to(status.device) if c.use_red \
            else status.new_zeros(())
        return pred

    def _measure_dense_velocities(self, pred: Dict[str, torch.Tensor], lidar: torch.Tensor,
                                  inputs: Dict[str, torch.Tensor]) -> None:
        """Replace ``dense_agent_velocities`` by the LiDAR-measured ones (not in the paper,
        :mod:`pie_agent.lidar_box_velocity`); the network's stay as ``dense_agent_velocities_network``."""
        from pie_agent.lidar_box_velocity import REFINE_SEARCH_M, lidar_box_velocities

        c = self.config
        keys = (PREVIOUS_LIDAR_KEY,) + ((VELOCITY_LIDAR_KEY,) if c.dense_velocity_lidar_refine_frames_back else ())
        for key in keys:
            if key not in inputs:
                raise KeyError(f"PIEModel: dense_velocity_lidar_search_m > 0 measures against earlier LiDAR frames and "
                               f"the feature dict lacks {key!r} (a cache written without it? rebuild it)")
        network = pred["dense_agent_velocities"]
        states = pred["dense_agent_states"].detach()
        with torch.no_grad():
            measured = lidar_box_velocities(lidar, inputs[PREVIOUS_LIDAR_KEY], states, network.detach(), c.bev_radius,
                                            HISTORY_INTERVAL_S * c.earlier_lidar_frames_back,
                                            search_m=c.dense_velocity_lidar_search_m)
            if c.dense_velocity_lidar_refine_frames_back:  # the nearer frame: less lag, searched near the first
                measured = lidar_box_velocities(lidar, inputs[VELOCITY_LIDAR_KEY], states, measured, c.bev_radius,
                                                HISTORY_INTERVAL_S * c.dense_velocity_lidar_refine_frames_back,
                                                search_m=REFINE_SEARCH_M)
        pred.update(dense_agent_velocities_network=network, dense_agent_velocities=measured.to(network.dtype))

    def _rerank(self, pred: Dict[str, torch.Tensor], status: torch.Tensor, lidar: torch.Tensor,
                inputs: Dict[str, torch.Tensor]) -> None:
        """Re-pick ``trajectory`` / ``trajectory_mode`` by the learned candidate scorer (not in the paper); the
        head's own pick stays as ``trajectory_mode_unchecked``."""
        from pie_agent.candidate_comfort import EGO_HISTORY_KEY
        from pie_agent.candidate_scorer import candidate_features, reads_comfort, reads_motion

        previous_lidar = inputs.get(PREVIOUS_LIDAR_KEY) if reads_motion(self._candidate_scorer) else None
        if reads_motion(self._candidate_scorer) and previous_lidar is None:
            raise KeyError(f"PIEModel: the candidate scorer reads the motion LiDAR features and the feature dict lacks "
                           f"{PREVIOUS_LIDAR_KEY!r} (build features with PIEConfig.motion_lidar_frames_back > 0)")
        ego_history = inputs.get(EGO_HISTORY_KEY) if reads_comfort(self._candidate_scorer) else None
        if reads_comfort(self._candidate_scorer) and ego_history is None:
            raise KeyError(f"PIEModel: the candidate scorer reads the history comfort features and the feature dict "
                           f"lacks {EGO_HISTORY_KEY!r} (a feature cache written before it: rebuild the cache)")
        simulated = None  # the candidates as the scorer drives them: simulated once for the features and the veto
        if ego_history is not None and self.config.collision_veto:
            from pie_agent.tracked_path import simulate_batch

            simulated = simulate_batch(pred["trajectory_candidates"], ego_history)
        features = candidate_features(pred, status, lidar, self.config.bev_radius,
                                      self.config.drivable_check_threshold, previous_lidar=previous_lidar,
                                      ego_history=ego_history, simulated=simulated)
        with torch.no_grad():
            scores = self._candidate_scorer.to(features.device)(features)
        if self.config.candidate_scorer_hc_gate:  # HC is exact here, so a hard rule rather than a learned preference
            from pie_agent.candidate_comfort import gate_on_comfort

            scores = gate_on_comfort(scores, features)
        if self.config.collision_veto:  # after the comfort gate: a collision costs more than discomfort
            scores = self._veto(pred, inputs, scores, simulated)
        self._repick(pred, scores.argmax(dim=-1))

    def _veto(self, pred: Dict[str, torch.Tensor], inputs: Dict[str, torch.Tensor], scores: torch.Tensor,
              simulated=None) -> torch.Tensor:
        """``scores`` (B, K) with the candidates that collide with the dense boxes ranked last (not in the paper,
        :mod:`pie_agent.collision_veto`); the (B, K) verdicts stay as ``trajectory_vetoed``; ``simulated``: the
        candidates' simulation if the caller has one."""
        from pie_agent.candidate_comfort import EGO_HISTORY_KEY
        from pie_agent.collision_veto import colliding_batch, veto_scores

        if EGO_HISTORY_KEY not in inputs:
            raise KeyError(f"PIEModel: collision_veto drives the candidates from the ego status and the feature dict "
                           f"lacks {EGO_HISTORY_KEY!r} (a feature cache written before it: rebuild the cache)")
        vetoed = colliding_batch(pred, inputs[EGO_HISTORY_KEY], self.config.collision_veto_threshold,
                                 self.config.collision_veto_lead_brake, simulated=simulated)
        pred["trajectory_vetoed"] = vetoed
        return veto_scores(scores, vetoed)

    @staticmethod
    def _repick(pred: Dict[str, torch.Tensor], mode: torch.Tensor) -> None:
        """``trajectory`` / ``trajectory_mode`` set to the (B,) candidate indices ``mode``; the head's own pick
        stays as ``trajectory_mode_unchecked``."""
        rows = torch.arange(len(mode), device=mode.device)
        pred.update(trajectory_mode_unchecked=pred["trajectory_mode"], trajectory_mode=mode,
                    trajectory=pred["trajectory_candidates"][rows, mode])

    def _check_drivable(self, pred: Dict[str, torch.Tensor]) -> None:
        """Re-pick ``trajectory`` / ``trajectory_mode`` with the drivable-area check (not in the paper); the head's
        own pick stays as ``trajectory_mode_unchecked``, the counts as ``trajectory_off_drivable`` (B, K)."""
        off = off_drivable_counts(pred["trajectory_candidates"], pred["bev_semantic_map"], self.config.bev_radius,
                                  self.config.drivable_check_threshold)
        mode = select_on_drivable(pred["trajectory_scores"], off)
        pred["trajectory_off_drivable"] = off
        self._repick(pred, mode)


__all__ = ["PIEModel", "FEATURE_KEYS"]
