"""PIEConfig: every architecture size, ablation switch and loss weight of the PIE planner in one dataclass.

Presets: :meth:`PIEConfig.paper` (the paper's 68.5M model), :meth:`PIEConfig.small` (CPU-trainable),
:meth:`PIEConfig.tiny` (unit tests / smoke runs), and the two baselines PIE extends,
:meth:`PIEConfig.diffusiondrive` and :meth:`PIEConfig.transfuser` (same code with the PIE blocks switched off).
Defaults follow navsim's ``TransfuserConfig`` and DiffusionDrive's config (see docs/pie_model.md).
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any, Dict, Optional, Tuple

_RESNETS = ("resnet18", "resnet34")


@dataclass
class PIEConfig:
    # ---- inputs (must match the feature builder) ----
    camera_height: int = 256
    camera_width: int = 1024
    lidar_resolution: int = 256  # square BEV histogram of the LiDAR points
    bev_radius: float = 32.0  # metres covered by the LiDAR BEV on each side of the ego (64 m x 64 m)
    status_dim: int = 8  # command one-hot (4) + velocity (2) + acceleration (2)
    num_poses: int = 8  # 4 s at 2 Hz

    # ---- backbone (Transfuser) ----
    image_architecture: str = "resnet34"
    lidar_architecture: str = "resnet34"
    backbone_width: int = 64  # width of ResNet stage 1; stages are width x (1, 2, 4, 8)
    image_pretrained_path: Optional[str] = None  # torchvision-format state dict (.pth), loaded if set
    lidar_pretrained_path: Optional[str] = None
    img_vert_anchors: int = 8
    img_horz_anchors: int = 32
    lidar_vert_anchors: int = 8
    lidar_horz_anchors: int = 8
    bev_features_channels: int = 64
    bev_upsample_factor: int = 2
    bev_down_sample_factor: int = 4
    # Not in the paper (Transfuser's BEV path has neither; both off = the paper): lateral FPN connections from the
    # LiDAR stages 1-3 into the top-down path, so the BEV feature resolves R/4 cells instead of an interpolated R/16
    # grid (8 m cells at bev_radius 64); and a semantic head that reads the front half of the BEV feature
    # (x >= 0, the target's rows) instead of learning a warp of the whole square onto it. docs/pie_model.md.
    bev_fpn_lateral: bool = False
    bev_semantic_front_crop: bool = False
    # Not in the paper: a CenterPoint-style vehicle head on the BEV feature (pie_agent/model/dense_agent_head.py);
    # the re-ranker's agent-clearance columns read its boxes instead of the agent head's. docs/pie_model.md.
    dense_agent_head: bool = False
    dense_head_channels: int = 0  # width of its 3x3 conv trunk; 0 = bev_features_channels (the first version)
    dense_head_convs: int = 1  # 3x3 conv + ReLU layers in that trunk (CenterPoint's task heads use 2)
    # > 0: decode its peaks by decoded-centre distance (m) instead of the 3x3 max-pool, which merges vehicles side by
    # side in neighbouring 2 m cells (bench/dense_decode_probe.py: +1.4-3.8 recall at 2-2.5 m); no weights change
    dense_decode_radius_m: float = 0.0
    # at inference, replace its boxes' velocities by the shift along each heading that lays the current LiDAR
    # returns onto the earlier frame's (pie_agent/lidar_box_velocity.py), searched within this many metres of the
    # network's own displacement; 0 = the network's velocities. Needs the earlier frame (earlier_lidar_frames_back)
    dense_velocity_lidar_search_m: float = 0.0
    # > 0 (and < earlier_lidar_frames_back): refine that velocity on the LiDAR of this many frames back, within
    # REFINE_SEARCH_M of it - the shorter interval halves the lag of a braking vehicle's mean speed (new feature key)
    dense_velocity_lidar_refine_frames_back: int = 0
    # NHWC convolutions: what oneDNN's bf16 kernels (CPU autocast, AMX) and tensor cores want; with
    # precision=bf16-mixed a PIE small step on 2 CPU cores takes ~0.8 s instead of 1.1 s. Weights keep their
    # state-dict layout (keys and shapes are unchanged), so checkpoints load either way.
    channels_last: bool = True

    # ---- GPT fusion (Transfuser; used when use_bdm=False) ----
    gpt_n_layer: int = 2
    gpt_n_head: int = 4
    gpt_block_exp: int = 4
    gpt_embd_pdrop: float = 0.1
    gpt_attn_pdrop: float = 0.1
    gpt_resid_pdrop: float = 0.1

    # ---- Bidirectional Mamba Fusion (paper Sec. III-A) ----
    use_bdm: bool = True
    bdm_layers: int = 2  # Mamba-2 layers per branch
    bdm_order: str = "+-"  # "+-": LiDAR-centric + image-centric; "++": both LiDAR-centric
    mamba_d_state: int = 128
    mamba_d_conv: int = 4
    mamba_expand: int = 2
    mamba_headdim: int = 64
    mamba_chunk_size: int = 64

    # ---- decoder (Transfuser decoder / Reasoning-Enhanced Decoder, Sec. III-B) ----
    d_model: int = 256
    d_ffn: int = 1024
    num_heads: int = 8
    num_decoder_layers: int = 3
    decoder_dropout: float = 0.0
    num_bounding_boxes: int = 30
    use_red: bool = True
    red_mamba_expand: int = 2
    red_mamba_d_state: int = 128
    red_mamba_headdim: int = 64
    num_experts: int = 3
    moe_hidden_dim: int = 768
    top_k: int = 2

    # ---- action-motion interaction (Sec. III-C) ----
    use_velocity_head: bool = True  # second cross-attention stage + per-agent velocity head
    use_ami: bool = True
    ami_shared: bool = True  # one cross-attention used twice (paper) vs two separate ones
    use_anchor_selection: bool = True  # three anchor sets chosen by the A-Head; off = one DiffusionDrive set
    anchor_path: Optional[str] = None  # .npz with left/straight/right (or .npy (20, 8, 2) single set)
    num_anchors: int = 20
    train_anchor_source: str = "command"  # which set is diffused in training: "command" | "action_head"

    # ---- trajectory head ----
    diffusion_head: bool = True  # off = Transfuser MLP head
    diffusion_layers: int = 2
    diffusion_dropout: float = 0.1  # DiffusionDrive's fixed dropout inside its decoder layers
    num_train_timesteps: int = 1000
    train_max_timestep: int = 50  # truncated: t ~ U{0, ..., 49}
    inference_start_timestep: int = 8
    inference_steps: int = 2
    inference_step_ratio: int = 10  # denoising timesteps (steps-1)*ratio ... 0  -> [10, 0]
    # not in the paper: at inference, pick among the candidates the BEV head keeps on the drivable area
    drivable_check: bool = False  # pie_agent.model.drivable_check
    drivable_check_threshold: float = 0.5  # a footprint point is off when P(road|centre line|vehicle) < this
    candidate_scorer_path: Optional[str] = None  # pie_agent.candidate_scorer file: re-pick by a learned score
    # with a comfort scorer: pick first among the candidates that pass history comfort (exact, from the ego history)
    candidate_scorer_hc_gate: bool = False  # pie_agent.candidate_comfort.gate_on_comfort
    # pick first among the candidates that do not hit the dense head's boxes (at their velocity, or with the leads on
    # the head's pick braking at collision_veto_lead_brake m/s^2; 0: no braking) by NAVSIM's at-fault rules, no map
    collision_veto: bool = False  # pie_agent.collision_veto; gates the re-ranker's pick, else the head's
    collision_veto_threshold: float = 0.5  # sigmoid(logit) of a dense box the veto believes in
    collision_veto_lead_brake: float = 3.0
    # > 0: also read the LiDAR of the frame this many steps (0.5 s) back, for the re-ranker's motion features
    motion_lidar_frames_back: int = 0  # pie_agent.lidar_motion; 0 = the current frame only (the paper's input)
    # > 0: the network's LiDAR branch also reads the histogram of the frame this many steps back, as one more input
    # channel after the current one (and the ground projection's), so it can see what moves (not in the paper)
    earlier_lidar_input: int = 0
    # edges (m) of height bands: the LiDAR branch also reads one histogram of the current sweep per band
    # [edges[i], edges[i + 1]), e.g. (0.2, 2.5, 100.0) tells car-high returns from taller ones; None = not (the
    # paper's one channel of everything above 0.2 m). Not in the paper (docs/learning_bench.md, "The misses")
    lidar_height_bands: Optional[Tuple[float, ...]] = None
    # ---- camera colours projected onto the ground plane as 4 more LiDAR-branch channels (not in the paper) ----
    ground_projection: bool = False  # pie_agent.ground_projection
    ground_height: float = 0.0  # z of the road surface in the ego frame (metres)

    # ---- loss weights ----
    trajectory_weight: float = 12.0  # diffusion: x sum over layers of (cls_w*focal + reg_w*L1); MLP head: x L1
    trajectory_cls_weight: float = 10.0
    trajectory_reg_weight: float = 8.0
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    agent_class_weight: float = 10.0
    agent_box_weight: float = 1.0
    dense_agent_weight: float = 5.0  # dense_agent_head: x (centre focal loss + box / velocity L1); not tuned
    bev_semantic_weight: float = 14.0
    # per-class weights of the BEV cross-entropy (num_bev_classes values, pie_agent.bev_semantic.BEV_CLASS_NAMES
    # order); None = unweighted (Transfuser's). Vehicles cover a few pixels and the unweighted head never paints them
    bev_class_weights: Optional[Tuple[float, ...]] = None
    num_bev_classes: int = 7
    # which map layers the BEV target calls road (pie_agent.bev_semantic.ROAD_TARGETS): "transfuser" (LANE +
    # INTERSECTION, walkways painted over them), "drivable_area" (DAC's layers, painted over the walkways) or
    # "drivable_area_exact" (the same, a pixel road iff its centre lies in them)
    bev_road_target: str = "transfuser"
    bev_semantic_height: int = 128
    bev_semantic_width: int = 256
    velocity_weight: float = 1.0  # lambda_v (not given in the paper)
    action_weight: float = 1.0  # lambda_a (not given in the paper)
    moe_aux_weight: float = 1.0  # multiplies the MoE block's own (already 1e-2-scaled) balancing loss

    # ---- optimiser (paper Sec. IV-A) ----
    lr: float = 2e-4
    weight_decay: float = 0.01

    def __post_init__(self) -> None:
        self.validate()

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        """Raise ValueError naming the offending field when the configuration cannot build a model."""
        def bad(name: str, why: str) -> None:
            raise ValueError(f"PIEConfig.{name}={getattr(self, name)!r}: {why}")

        for name in ("image_architecture", "lidar_architecture"):
            if getattr(self, name) not in _RESNETS:
                bad(name, f"must be one of {_RESNETS}")
        if self.bdm_order not in ("+-", "++"):
            bad("bdm_order", 'must be "+-" or "++"')
        if self.train_anchor_source not in ("command", "action_head"):
            bad("train_anchor_source", 'must be "command" or "action_head"')
        for name in ("camera_height", "camera_width", "lidar_resolution"):
            if getattr(self, name) % 32 != 0 or getattr(self, name) <= 0:
                bad(name, "must be a positive multiple of 32 (ResNet stride)")
        if self.d_model % self.num_heads != 0:
            bad("d_model", f"must be divisible by num_heads={self.num_heads}")
        if self.backbone_width % self.gpt_n_head != 0:
            bad("backbone_width", f"must be divisible by gpt_n_head={self.gpt_n_head}")
        if not 1 <= self.top_k <= self.num_experts:
            bad("top_k", f"must be in [1, num_experts={self.num_experts}]")
        for name in ("bdm_layers", "num_decoder_layers", "diffusion_layers", "num_anchors", "num_experts",
                     "inference_steps", "num_bounding_boxes", "moe_hidden_dim", "dense_head_convs"):
            if getattr(self, name) < 1:
                bad(name, "must be >= 1")
        if self.dense_head_channels < 0:
            bad("dense_head_channels", "must be >= 0 (0: bev_features_channels)")
        if isinstance(self.dense_decode_radius_m, bool) or not isinstance(self.dense_decode_radius_m, (int, float)) \
                or not 0.0 <= self.dense_decode_radius_m < float("inf"):
            bad("dense_decode_radius_m", "must be a finite distance in metres >= 0 (0: the 3x3 max-pool)")
        search = self.dense_velocity_lidar_search_m
        if isinstance(search, bool) or not isinstance(search, (int, float)) or not 0.0 <= search < float("inf"):
            bad("dense_velocity_lidar_search_m", "must be a finite distance in metres >= 0 (0: the network's velocity)")
        if search and not (self.dense_agent_head and self.earlier_lidar_frames_back):
            bad("dense_velocity_lidar_search_m", "measures the dense head's boxes against the earlier LiDAR frame: "
                                                 "needs dense_agent_head and earlier_lidar_input (or "
                                                 "motion_lidar_frames_back) > 0")
        refine = self.dense_velocity_lidar_refine_frames_back
        if isinstance(refine, bool) or not isinstance(refine, int) or refine < 0:
            bad("dense_velocity_lidar_refine_frames_back", "must be an integer >= 0 (0: no refinement)")
        if refine and not (search and refine < self.earlier_lidar_frames_back):
            bad("dense_velocity_lidar_refine_frames_back", "refines the LiDAR velocity on a later frame: needs "
                                                           "dense_velocity_lidar_search_m > 0 and a frame nearer than "
                                                           f"the earlier one ({self.earlier_lidar_frames_back} back)")
        if not 0 < self.train_max_timestep <= self.num_train_timesteps:
            bad("train_max_timestep", "must be in (0, num_train_timesteps]")
        if self.drivable_check and not self.diffusion_head:
            bad("drivable_check", "needs the diffusion head's candidates (diffusion_head=True)")
        if self.candidate_scorer_path is not None:
            if not isinstance(self.candidate_scorer_path, str):
                bad("candidate_scorer_path", "must be a path string or None")
            if not self.diffusion_head or self.drivable_check:
                bad("candidate_scorer_path", "needs the diffusion head's candidates and excludes drivable_check")
        if self.candidate_scorer_hc_gate and self.candidate_scorer_path is None:
            bad("candidate_scorer_hc_gate", "gates the learned re-ranker's pick: set candidate_scorer_path too")
        if self.collision_veto and not (self.dense_agent_head and self.diffusion_head and not self.drivable_check):
            bad("collision_veto", "reads the dense head's boxes and gates the diffusion head's candidates: needs "
                                  "dense_agent_head and diffusion_head, and excludes drivable_check")
        if not 0.0 < self.collision_veto_threshold < 1.0:
            bad("collision_veto_threshold", "must be a probability in (0, 1)")
        brake = self.collision_veto_lead_brake
        if isinstance(brake, bool) or not isinstance(brake, (int, float)) or not 0.0 <= brake < float("inf"):
            bad("collision_veto_lead_brake", "must be a finite deceleration in m/s^2 >= 0 (0: no braking hypothesis)")
        for name in ("motion_lidar_frames_back", "earlier_lidar_input"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 3:
                bad(name, "must be an integer in [0, 3] (NAVSIM's 4 history frames)")
        if self.motion_lidar_frames_back and self.earlier_lidar_input and \
                self.motion_lidar_frames_back != self.earlier_lidar_input:
            bad("earlier_lidar_input", f"reads frame {self.earlier_lidar_input} back, the re-ranker's motion features "
                                       f"frame {self.motion_lidar_frames_back}: the features hold one earlier frame")
        for field in dataclasses.fields(self):
            if field.name.endswith("_weight"):  # a negative or NaN weight would train the wrong way without a word
                value = getattr(self, field.name)
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value < float("inf"):
                    bad(field.name, "must be a finite number >= 0 (a loss weight)")
        if not 0.0 < self.drivable_check_threshold < 1.0:
            bad("drivable_check_threshold", "must be a probability in (0, 1)")
        top = (self.inference_steps - 1) * self.inference_step_ratio
        if not 0 <= self.inference_start_timestep < self.num_train_timesteps or top >= self.num_train_timesteps:
            bad("inference_start_timestep", "timesteps must lie inside the schedule")
        if self.anchor_path is not None and not isinstance(self.anchor_path, str):
            bad("anchor_path", "must be a path string or None")
        from pie_agent.bev_semantic import ROAD_TARGETS  # here, not at the top: config stays importable alone

        if self.bev_road_target not in ROAD_TARGETS:
            bad("bev_road_target", f"must be one of {sorted(ROAD_TARGETS)}")
        if self.lidar_height_bands is not None:
            try:
                edges = tuple(float(edge) for edge in self.lidar_height_bands)
            except (TypeError, ValueError):
                bad("lidar_height_bands", "must be a list of heights in metres or None")
            if len(edges) < 2 or not all(low < high for low, high in zip(edges[:-1], edges[1:])) or \
                    not all(abs(edge) < float("inf") for edge in edges):
                bad("lidar_height_bands", f"must be >= 2 strictly increasing finite heights, got {edges}")
            self.lidar_height_bands = edges  # a YAML / Hydra list becomes a tuple
        if self.bev_class_weights is not None:
            try:
                weights = tuple(float(w) for w in self.bev_class_weights)
            except (TypeError, ValueError):
                bad("bev_class_weights", f"must be {self.num_bev_classes} numbers or None")
            if len(weights) != self.num_bev_classes or not all(0.0 < w < float("inf") for w in weights):
                bad("bev_class_weights", f"must be {self.num_bev_classes} positive finite numbers (one per BEV class)")
            self.bev_class_weights = weights  # a YAML / Hydra list becomes a tuple

    # --------------------------------------------------------- derived flags
    @property
    def earlier_lidar_frames_back(self) -> int:
        """Which earlier LiDAR frame the features hold (``previous_lidar_feature``): the network's
        (``earlier_lidar_input``) or the re-ranker's (``motion_lidar_frames_back``); 0 = none."""
        return self.earlier_lidar_input or self.motion_lidar_frames_back

    @property
    def lidar_band_channels(self) -> int:
        """How many height-band histograms the LiDAR branch reads beside the paper's one (``lidar_height_bands``)."""
        return len(self.lidar_height_bands) - 1 if self.lidar_height_bands else 0

    @property
    def use_action_head(self) -> bool:
        """The A-Head exists when anchors are selected by it or AMI consumes the action feature."""
        return self.use_anchor_selection or self.use_ami

    @property
    def use_second_stage(self) -> bool:
        """Encoder self-attention + second cross-attention per decoder layer (the velocity/motion features)."""
        return self.use_velocity_head or self.use_ami

    @property
    def bev_semantic_frame(self):
        return (self.bev_semantic_height, self.bev_semantic_width)

    # ------------------------------------------------------------- presets
    @classmethod
    def paper(cls, **overrides: Any) -> "PIEConfig":
        """The paper's model (68.5M parameters in Table III): DD + BDM + RED + AMI + anchor selection."""
        return cls(**overrides)

    @classmethod
    def diffusiondrive(cls, **overrides: Any) -> "PIEConfig":
        """DiffusionDrive (60.72M): GPT fusion, plain decoder, one anchor set, truncated diffusion head."""
        base = dict(use_bdm=False, use_red=False, use_velocity_head=False, use_ami=False,
                    use_anchor_selection=False, diffusion_head=True)
        base.update(overrides)
        return cls(**base)

    @classmethod
    def transfuser(cls, **overrides: Any) -> "PIEConfig":
        """navsim's Transfuser (55,970,149 parameters): DiffusionDrive mode with the MLP head and its weights."""
        base = dict(diffusion_head=False, trajectory_weight=10.0, bev_semantic_weight=10.0)
        base.update(overrides)
        return cls.diffusiondrive(**base)

    @classmethod
    def small(cls, **overrides: Any) -> "PIEConfig":
        """Every PIE block at CPU-trainable size: 128x512 camera, ResNet-18 at half width, d_model 128."""
        base = dict(
            camera_height=128, camera_width=512, image_architecture="resnet18", lidar_architecture="resnet18",
            backbone_width=32, img_vert_anchors=4, img_horz_anchors=16, lidar_vert_anchors=4,
            lidar_horz_anchors=4, bev_features_channels=32, mamba_d_state=64, mamba_headdim=32,
            d_model=128, d_ffn=512, num_heads=4, red_mamba_d_state=64, red_mamba_headdim=32,
            moe_hidden_dim=384,
        )
        base.update(overrides)
        return cls(**base)

    @classmethod
    def tiny(cls, **overrides: Any) -> "PIEConfig":
        """Smallest model that still runs every block (unit tests): 64x256 camera, 64x64 LiDAR, d_model 32."""
        base = dict(
            camera_height=64, camera_width=256, lidar_resolution=64, image_architecture="resnet18",
            lidar_architecture="resnet18", backbone_width=8, img_vert_anchors=2, img_horz_anchors=8,
            lidar_vert_anchors=2, lidar_horz_anchors=2, bev_features_channels=8, gpt_n_head=2,
            mamba_d_state=16, mamba_headdim=8, mamba_chunk_size=16, d_model=32, d_ffn=64, num_heads=2,
            num_decoder_layers=2, red_mamba_d_state=16, red_mamba_headdim=16, moe_hidden_dim=48,
            num_bounding_boxes=6, bev_semantic_height=16, bev_semantic_width=32,
        )
        base.update(overrides)
        return cls(**base)

    # ----------------------------------------------------------- (de)serialise
    def to_dict(self) -> Dict[str, Any]:
        """Plain values (tuples as lists), so YAML, Hydra and checkpoints hold it as written."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, values: Dict[str, Any], source: str = "<dict>") -> "PIEConfig":
        """Build from a mapping. An optional ``preset`` key (paper|small|tiny|diffusiondrive|transfuser)
        picks the starting point; the other keys override it. Unknown keys raise ValueError."""
        if not isinstance(values, dict):
            raise ValueError(f"{source}: expected a mapping of PIEConfig fields, got {type(values).__name__}")
        values = dict(values)
        preset = values.pop("preset", "paper")
        presets = {"paper": cls.paper, "small": cls.small, "tiny": cls.tiny,
                   "diffusiondrive": cls.diffusiondrive, "transfuser": cls.transfuser}
        if preset not in presets:
            raise ValueError(f"{source}: unknown preset {preset!r}; choose one of {sorted(presets)}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"{source}: unknown PIEConfig field(s) {unknown}")
        try:
            return presets[preset](**values)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{source}: {err}") from err

    @classmethod
    def from_yaml(cls, path: str) -> "PIEConfig":
        """Load a YAML file holding a mapping of fields (optionally ``preset: small``)."""
        import yaml

        if not os.path.isfile(path):
            raise FileNotFoundError(f"PIE config file not found: {path}")
        with open(path, "r", encoding="utf-8") as handle:
            values = yaml.safe_load(handle) or {}
        return cls.from_dict(values, source=path)

    def to_yaml(self, path: str) -> None:
        import yaml

        with open(path, "w", encoding="utf-8") as handle:
            yaml.safe_dump(self.to_dict(), handle, sort_keys=False)


__all__ = ["PIEConfig"]
