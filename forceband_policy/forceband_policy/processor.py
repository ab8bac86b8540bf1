"""Normalisation of observations and actions, and the one preprocessing function that training and inference
both call (openpi's habit: one transform stack; the augmentation is a training-only step plugged into it).

The statistics are buffers of `PolicyProcessor`, so they live in the checkpoint's state dict beside the
weights (diffusion_policy's normalizer habit): a checkpoint needs nothing beside it.

Conventions (diffusion_policy's for pose actions): positions, in the chunk's action frame (config.action_positions:
the base frame, or offsets from the TCP or from the tracked object observed at the chunk's start; the table-plane
ones through the symmetric log of config.planar_log_scale_m), are range-normalised to [-1, 1] over the training
chunks; r6D columns pass through
(already within [-1, 1], and scaling them per column would break their unit length); g is range-normalised over
[0, 1]; f over its observed range. Tokens: every position, scalar and
force column is range-normalised per token row (the hand row and each entity row have their own ranges); the
one-hot and r6D columns pass through. A column that never changes in the data maps to 0.
The image: uint8 RGB (B, H, W, 3) -> float (B, 3, H, W), scaled to [0, 1], then standardised with the encoder's
mean and std.
"""
import numpy as np
import torch
from torch import nn

from forceband_retarget.rotations import from_r6d, make_pose
from forceband_retarget.tokens import TOKEN_LAYOUT

from forceband_policy.configuration import ACTION_DIM, FORCE, GRASP, POSITION, ROTATION_6D, PolicyConfig

_CONSTANT = 1e-6
IMAGE_STATISTICS = {"cnn": ((0.5, 0.5, 0.5), (0.25, 0.25, 0.25)),
                    "dinov3": ((0.485, 0.456, 0.406), (0.229, 0.224, 0.225))}
"""(mean, std) per encoder on [0, 1] pixels: ImageNet's for the pretrained ViT, a plain centring otherwise."""


def _columns(name: str) -> list:
    start, stop = TOKEN_LAYOUT["columns"][name]
    return list(range(start, stop))


def token_scaled_columns() -> list:
    """Token columns that are range-normalised; the rest (one-hot, r6D) pass through."""
    return sorted(_columns("entity_position") + _columns("hand_in_entity_position") + _columns("scalar")
                  + _columns("force_n"))


TOKEN_FORCE_COLUMN = TOKEN_LAYOUT["columns"]["force_n"][0]
_POSITION_START = TOKEN_LAYOUT["columns"]["entity_position"][0]
TOKEN_PLANAR = slice(_POSITION_START, _POSITION_START + 2)
"""Token columns of an entity's position in the table plane (scene x, y)."""
TOKEN_POSITION = slice(*TOKEN_LAYOUT["columns"]["entity_position"])
TOKEN_R6D = slice(*TOKEN_LAYOUT["columns"]["entity_r6d"])
OBJECT_ROW = 1 + TOKEN_LAYOUT["entity_kinds"][1:].index("object")
"""Token row of the manipulated object (row 0 is the hand)."""
GRASP_SCALAR_COLUMN = TOKEN_LAYOUT["columns"]["scalar"][0]
FIT_TURNS = 9
"""Angles (evenly across the turn augmentation's range) the statistics are fitted over: 45 deg apart for the
default +-180 deg, so a planar vector turned between two of them exceeds the fitted range by at most 8 %."""
FIT_PERTURBED_COPIES = 3
"""Perturbed copies (perturb_state) of the training frames per turn the statistics are fitted over, so that the
perturbations' tails stay within the fitted ranges."""
FINE_OFFSET_SCALE_M = 0.02
"""Scale of the fine relation features tanh(offset / scale): resolution where the jaws need it, within a few
centimetres of the object or the target, which range-normalised offsets over the whole table lack."""


PLANAR = slice(POSITION.start, POSITION.start + 2)
"""Action columns of the table-plane position (base x, y)."""
PLANAR_LOG_LIMIT = 20.0
"""The symmetric log's inverse clamps its argument to +-this (at most scale * e^20 metres, finite, and the
workspace clip applies after), whatever a diverging network emits."""


HISTORY_COLUMNS = 5
"""Relation columns of the earlier state (config.history_steps): the TCP's displacement since (3), its g and f."""


def relation_dim(num_tokens: int, token_dim: int, history: bool = False) -> int:
    """Width of PolicyProcessor.relation_features (with the earlier state's columns when `history`)."""
    return num_tokens * token_dim + ACTION_DIM + 2 * (num_tokens - 1) + (HISTORY_COLUMNS if history else 0)


def action_scaled_columns() -> list:
    return list(range(POSITION.start, POSITION.stop)) + [GRASP, FORCE]


class _Extent:
    """Running per-element minimum and maximum over the first axis of the arrays added."""

    def __init__(self):
        self.low = self.high = None

    def add(self, values: np.ndarray):
        low, high = values.min(axis=0), values.max(axis=0)
        self.low = low if self.low is None else np.minimum(self.low, low)
        self.high = high if self.high is None else np.maximum(self.high, high)

    @property
    def range(self):
        return self.low, self.high


def _tracked_object_in_base(tokens, state, rotation_base_scene):
    """(B, T, D) tokens and (B, 11) states (numpy or torch alike) -> (B, 3): the tracked object's position in the
    base frame, the observed TCP plus the tokens' hand-to-object offset (scene frame) turned into the base frame."""
    offset = tokens[..., OBJECT_ROW, TOKEN_POSITION] - tokens[..., 0, TOKEN_POSITION]
    return state[..., POSITION] + offset @ rotation_base_scene.T


def _turn_r6d(r6d, rotation):
    """r6D vectors (..., 6) of rotations R -> those of rotation @ R (rotation (..., 3, 3) broadcasting)."""
    turned = np.array(r6d, dtype=float)
    for half in (slice(0, 3), slice(3, 6)):
        turned[..., half] = np.einsum("...ij,...j->...i", rotation, turned[..., half])
    return turned


def demonstrated_grip(tokens, object_names, valid, binary_threshold: float) -> np.ndarray:
    """(N,) bool: the demonstrated hand grips its object in the frame (tokens (N, T, D), object_names (N,)).
    Retargeting's contact gate (forceband_retarget.pipeline.contact_gate: the pinch point on the object's faces,
    the jaws closed to its width) on the hand and object tokens; for an object of unknown size (or an invalid
    frame), g below binary_threshold. What the binary baseline learns as "closed": a person's aperture on an
    object is its width, which is more than half the 2F-85's stroke for six of the nine Table-2 objects."""
    from forceband_driver.schema import GRIPPER_STROKE_MM
    from forceband_retarget.pipeline import CONTACT_APERTURE_MM, CONTACT_GATE_M, contact_gate, object_box_m

    tokens = np.asarray(tokens, dtype=float)
    grasp = tokens[:, 0, GRASP_SCALAR_COLUMN]
    grip = grasp < binary_threshold
    names = np.asarray(object_names, dtype=object)
    for name in set(names.tolist()):
        rows = np.flatnonzero((names == name) & np.asarray(valid, dtype=bool))
        if not len(rows) or object_box_m(name) is None:
            continue
        pose = make_pose(from_r6d(tokens[rows, OBJECT_ROW, TOKEN_R6D]), tokens[rows, OBJECT_ROW, TOKEN_POSITION])
        grip[rows] = contact_gate(tokens[rows, 0, TOKEN_POSITION], name, pose, CONTACT_GATE_M,
                                  GRIPPER_STROKE_MM * grasp[rows], CONTACT_APERTURE_MM)
    return grip


def turn_about_object(tokens, state, action, rotation_base_scene, angle_rad, past_state):
    """The same scene turned by angle_rad (B,) about the vertical axis through each sample's tracked object:
    tokens (B, T, D) in the scene frame, states (B, 11), action chunks (B, K, 11) and the earlier states (B, 11)
    in the base frame (T_base_scene rotation `rotation_base_scene`) -> turned copies of the same dtypes, in that
    order, the earlier state about the same axis as the current one. Every row's position and rotation turn,
    the hand-in-entity columns do not (both of their ends turn), g and f do not. A pick-and-place on a table is
    the same task turned about the vertical, so this is data the demonstrations imply but do not hold: 15
    placements show the carry in 15 directions, the turned copies in every direction."""
    from scipy.spatial.transform import Rotation

    rotation_base_scene = np.asarray(rotation_base_scene, dtype=float)
    turn_scene = Rotation.from_euler("z", np.asarray(angle_rad, dtype=float)[:, None]).as_matrix()
    turn_base = np.einsum("ij,bjk,lk->bil", rotation_base_scene, turn_scene, rotation_base_scene)
    centre_scene = tokens[:, OBJECT_ROW, TOKEN_POSITION].astype(float)
    centre_base = _tracked_object_in_base(tokens.astype(float), state.astype(float), rotation_base_scene)
    turned_tokens, turned_action = np.array(tokens), np.array(action)
    turned_tokens[..., TOKEN_POSITION] = centre_scene[:, None] + np.einsum(
        "bij,btj->bti", turn_scene, tokens[..., TOKEN_POSITION] - centre_scene[:, None])
    turned_tokens[..., TOKEN_R6D] = _turn_r6d(tokens[..., TOKEN_R6D], turn_scene[:, None])
    turned_action[..., POSITION] = centre_base[:, None] + np.einsum(
        "bij,bkj->bki", turn_base, action[..., POSITION] - centre_base[:, None])
    turned_action[..., ROTATION_6D] = _turn_r6d(action[..., ROTATION_6D], turn_base[:, None])

    def turned_state(states):
        states = np.array(states)
        states[:, POSITION] = centre_base + np.einsum("bij,bj->bi", turn_base, states[:, POSITION] - centre_base)
        states[:, ROTATION_6D] = _turn_r6d(states[:, ROTATION_6D], turn_base)
        return states

    return turned_tokens, turned_state(state), turned_action, turned_state(past_state)


ON_TABLE_M = 0.01
AWAY_FROM_OBJECT_M = 0.015


def perturb_approach(tokens, state, past_state, rotation_base_scene, sigma_m: float, rng):
    """DART-style state perturbation for frames of the approach (the object on the table, the hand more than
    AWAY_FROM_OBJECT_M from it in the table plane): the observed hand is moved by a random planar offset
    (sigma_m per axis, clipped at 2 sigma) in the hand token, every entity's hand-in-entity pose, the state and
    the earlier state (an arm off the path has been off it a while), while the chunk's targets stay where the
    demonstration went. The demonstrations alone show each approach from one path; this shows it from around
    that path, which is what a closed loop needs when the arm is off the demonstrated path (the image is left
    as it is). Returns perturbed copies."""
    hand_xyz, object_xyz = tokens[:, 0, TOKEN_POSITION], tokens[:, OBJECT_ROW, TOKEN_POSITION]
    approach = (object_xyz[:, 2] < ON_TABLE_M) & \
        (np.linalg.norm(hand_xyz[:, :2] - object_xyz[:, :2], axis=1) > AWAY_FROM_OBJECT_M)
    offset = np.zeros((len(tokens), 3))
    offset[:, :2] = np.clip(rng.normal(0.0, sigma_m, (len(tokens), 2)), -2 * sigma_m, 2 * sigma_m)
    offset[~approach] = 0.0
    return _move_hand(tokens, state, past_state, rotation_base_scene, offset, with_object=False)


def perturb_carry(tokens, state, past_state, rotation_base_scene, sigma_m: float, rng):
    """The same for frames of the carry (the object lifted off the table): hand and object move together by a
    random offset (sigma_m per axis, clipped at 2 sigma, never below the table), the target stays, and the
    chunk's targets stay where the demonstration went. A learned carry drifts off the demonstrated one (lower,
    slower, to one side), and from there the demonstrations alone show no way back. Returns perturbed copies."""
    object_z = tokens[:, OBJECT_ROW, TOKEN_POSITION][:, 2]
    offset = np.clip(rng.normal(0.0, sigma_m, (len(tokens), 3)), -2 * sigma_m, 2 * sigma_m)
    offset[:, 2] = np.maximum(offset[:, 2], ON_TABLE_M - object_z)
    offset[object_z <= ON_TABLE_M] = 0.0
    return _move_hand(tokens, state, past_state, rotation_base_scene, offset, with_object=True)


def perturb_state(tokens, state, past_state, rotation_base_scene, config, rng):
    """Both perturbations as the config sets them (approach_perturbation_m, carry_perturbation_m)."""
    if config.approach_perturbation_m > 0:
        tokens, state, past_state = perturb_approach(tokens, state, past_state, rotation_base_scene,
                                                     config.approach_perturbation_m, rng)
    if config.carry_perturbation_m > 0:
        tokens, state, past_state = perturb_carry(tokens, state, past_state, rotation_base_scene,
                                                  config.carry_perturbation_m, rng)
    return tokens, state, past_state


def _move_hand(tokens, state, past_state, rotation_base_scene, offset, with_object: bool):
    """Copies with the observed hand (and the held object, with_object) moved by offset (B, 3) in the scene
    frame: token positions, the hand-in-entity poses of the entities that stay, the state and the earlier state."""
    hand_in_entity = slice(*TOKEN_LAYOUT["columns"]["hand_in_entity_position"])
    tokens, state, past_state = tokens.copy(), state.copy(), past_state.copy()
    tokens[:, 0, TOKEN_POSITION] += offset
    staying = np.ones(tokens.shape[1], dtype=bool)
    staying[0] = False
    if with_object:
        tokens[:, OBJECT_ROW, TOKEN_POSITION] += offset
        staying[OBJECT_ROW] = False
    entity_rotation = from_r6d(tokens[:, staying, TOKEN_R6D].astype(float))          # (B, E, 3, 3) scene
    tokens[:, staying, hand_in_entity] += np.einsum("beji,bj->bei", entity_rotation, offset)
    offset_base = offset @ np.asarray(rotation_base_scene).T
    state[:, POSITION] += offset_base
    past_state[:, POSITION] += offset_base
    return tokens, state, past_state


class RangeNormaliser(nn.Module):
    """x -> (x - centre) / half_range on the scaled columns, identity elsewhere; statistics are buffers."""

    def __init__(self, shape, scaled_columns):
        super().__init__()
        scaled = torch.zeros(shape, dtype=torch.bool)
        scaled[..., list(scaled_columns)] = True
        self.register_buffer("scaled", scaled)
        self.register_buffer("centre", torch.zeros(shape))
        self.register_buffer("half_range", torch.ones(shape))

    def fit(self, low: np.ndarray, high: np.ndarray, fixed: dict = None):
        """low/high: per-element minimum and maximum over the training data; fixed: {column: (low, high)}
        ranges known a priori (g in [0, 1])."""
        low = torch.as_tensor(np.asarray(low, dtype=np.float32)).clone()
        high = torch.as_tensor(np.asarray(high, dtype=np.float32)).clone()
        for column, (column_low, column_high) in (fixed or {}).items():
            low[..., column], high[..., column] = column_low, column_high
        if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
            raise ValueError("normalisation statistics are not finite: the training data holds NaN or inf "
                             "in frames marked valid")
        half = (high - low) / 2
        constant = half < _CONSTANT
        self.centre.copy_(torch.where(self.scaled, torch.where(constant, low, (high + low) / 2), 0.0))
        self.half_range.copy_(torch.where(self.scaled & ~constant, half, 1.0))

    def normalise(self, x):
        return (x - self.centre) / self.half_range

    def unnormalise(self, x):
        return x * self.half_range + self.centre


class PolicyProcessor(nn.Module):
    """Observation and action normalisation for one variant; see the module docstring."""

    def __init__(self, config: PolicyConfig, num_tokens: int):
        super().__init__()
        self.config = config
        self.num_tokens = num_tokens
        self.token_dim = TOKEN_LAYOUT["token_dim"]
        self.tokens = RangeNormaliser((num_tokens, self.token_dim), token_scaled_columns())
        self.state = RangeNormaliser((ACTION_DIM,), action_scaled_columns())
        self.action = RangeNormaliser((ACTION_DIM,), action_scaled_columns())
        width = relation_dim(num_tokens, self.token_dim, config.history_steps > 0)
        self.relation = RangeNormaliser((width,), range(width))
        self.register_buffer("rotation_base_scene", torch.eye(3))
        mean, std = IMAGE_STATISTICS[config.encoder]
        self.register_buffer("image_mean", torch.tensor(mean).view(1, 3, 1, 1))
        self.register_buffer("image_std", torch.tensor(std).view(1, 3, 1, 1))

    def fit(self, frames, chunk_size: int):
        """Statistics from the training frames (data.Frames): tokens and state of the sampled frames, and every
        unmasked chunk step's action in its chunk's action frame; T_base_scene's rotation for the object frame.
        With the turn augmentation (config.turn_augmentation_deg) they cover the frames turned by FIT_TURNS
        angles across its range too, and perturbed copies of each (perturb_state), so a turned and perturbed
        sample stays within the ranges the network is trained on."""
        grasp_range = {GRASP: (0.0, 1.0)}
        rotation = np.asarray(frames.rotation_base_scene, dtype=float)
        self.rotation_base_scene.copy_(torch.as_tensor(rotation, dtype=torch.float32))
        starts = frames.sample_starts(self.config.lead_in_motion_m)
        chunk, mask = frames.chunk(starts, chunk_size)
        past = frames.state[frames.past_index(starts, self.config.history_steps)]
        extent = {name: _Extent() for name in ("tokens", "state", "relation", "action")}
        limit = self.config.turn_augmentation_deg
        for turn, angle in enumerate(np.radians(np.linspace(-limit, limit, FIT_TURNS) if limit > 0 else [0.0])):
            tokens, state, action, past_state = turn_about_object(
                frames.tokens[starts], frames.state[starts], chunk, rotation, np.full(len(starts), angle), past)
            rng = np.random.default_rng(turn)
            perturbed = [perturb_state(tokens, state, past_state, rotation, self.config, rng)
                         for _ in range(FIT_PERTURBED_COPIES)]
            for tokens, state, past_state in [(tokens, state, past_state), *perturbed]:
                tokens, state = torch.as_tensor(tokens), torch.as_tensor(state)
                extent["tokens"].add(tokens.numpy())
                extent["state"].add(state.numpy())
                extent["relation"].add(self._relation(tokens, state, torch.as_tensor(past_state)).numpy())
                origin = self.action_origin(tokens, state)
                extent["action"].add(self.to_action_frame(torch.as_tensor(action), origin).numpy()[mask])
        self.tokens.fit(*extent["tokens"].range)
        self.state.fit(*extent["state"].range, grasp_range)
        self.relation.fit(*extent["relation"].range)
        self.action.fit(*extent["action"].range, grasp_range)

    def _relation(self, tokens, state, past_state):
        return self.relation_features(tokens, state, past_state if self.config.history_steps > 0 else None)

    @staticmethod
    def relation_features(tokens, state, past_state=None):
        """(B, T, D) tokens, (B, 11) state [, (B, 11) earlier state] -> (B, relation_dim): the observation with
        every row's table-plane position taken relative to the hand's and the state's x, y dropped, then each
        entity's planar offset once more at fine scale (tanh(offset / FINE_OFFSET_SCALE_M)), and with an
        earlier state the TCP's displacement since and that state's g and f (HISTORY_COLUMNS), so the chunk
        prior sees the same input for the same hand-object-target arrangement and motion anywhere on the
        table. It cannot learn the map from each demonstrated placement to its grasp point (15 placements per
        object are too few to pin it down), only the map from relations to motion, which holds on placements
        never demonstrated."""
        tokens = tokens.clone()
        tokens[..., TOKEN_PLANAR] = tokens[..., TOKEN_PLANAR] - tokens[..., :1, TOKEN_PLANAR]
        fine = torch.tanh(tokens[..., 1:, TOKEN_PLANAR] / FINE_OFFSET_SCALE_M).flatten(-2)
        state = state.to(tokens.dtype)
        state_off_the_plane = state.clone()
        state_off_the_plane[..., 0:2] = 0.0
        columns = [tokens.flatten(-2), state_off_the_plane, fine]
        if past_state is not None:
            past_state = past_state.to(tokens.dtype)
            columns += [state[..., POSITION] - past_state[..., POSITION], past_state[..., GRASP:]]
        return torch.cat(columns, dim=-1)

    def action_origin(self, tokens, state):
        """(B, T, D) tokens and (B, 11) states observed at chunk starts -> (B, 3): the base-frame point the
        chunks' positions are offsets from (config.action_positions). relative: the TCP; object: the tracked
        object (_tracked_object_in_base); absolute: the base origin."""
        dtype = self.rotation_base_scene.dtype
        origin = state[..., POSITION].to(dtype)
        if self.config.action_positions == "absolute":
            return torch.zeros_like(origin)
        if self.config.action_positions == "object":
            return _tracked_object_in_base(tokens.to(dtype), state.to(dtype), self.rotation_base_scene)
        return origin

    def to_action_frame(self, action, origin):
        """Raw actions (M, 11) with their chunks' origins (M, 3), or chunks (B, K, 11) with (B, 3) -> the
        frame the flow works in: positions minus the origin, the planar ones through the symmetric log
        (config.planar_log_scale_m)."""
        action = self._shift_positions(action, origin, -1.0)
        scale = self.config.planar_log_scale_m
        if scale > 0:
            planar = action[..., PLANAR]
            action[..., PLANAR] = torch.sign(planar) * torch.log1p(planar.abs() / scale)
        return action

    def from_action_frame(self, action, origin):
        scale = self.config.planar_log_scale_m
        if scale > 0:
            action = action.clone()
            planar = action[..., PLANAR].clamp(-PLANAR_LOG_LIMIT, PLANAR_LOG_LIMIT)
            action[..., PLANAR] = torch.sign(planar) * scale * torch.expm1(planar.abs())
        return self._shift_positions(action, origin, 1.0)

    @staticmethod
    def _shift_positions(action, origin, sign: float):
        shift = origin.to(action.dtype)
        if action.dim() > shift.dim():
            shift = shift[..., None, :]
        action = action.clone()
        action[..., POSITION] = action[..., POSITION] + sign * shift
        return action

    def preprocess(self, image, tokens, state, past_state, augment=None) -> dict:
        """THE observation transform of training and inference. image uint8 (B, H, W, 3), tokens (B, T, D),
        state and the state history_steps earlier (B, 11; unused without history), torch tensors -> network
        inputs. `augment(image01) -> image01` is training only."""
        image = image.permute(0, 3, 1, 2).to(self.image_mean.dtype) / 255.0
        if augment is not None:
            image = augment(image)
        tokens, state = tokens.to(self.image_mean.dtype), state.to(self.image_mean.dtype)
        relation = self.relation.normalise(self._relation(tokens, state, past_state))
        tokens = self.tokens.normalise(tokens)
        state = self.state.normalise(state)
        if not self.config.uses_force_observation:
            tokens = tokens.clone()
            tokens[..., 0, TOKEN_FORCE_COLUMN] = 0.0
            state = state.clone()
            state[..., FORCE] = 0.0
            relation = relation.clone()
            force_columns = [TOKEN_FORCE_COLUMN, self.num_tokens * self.token_dim + FORCE]
            if self.config.history_steps > 0:
                force_columns.append(relation.shape[-1] - 1)
            relation[..., force_columns] = 0.0
        return {"image": (image - self.image_mean) / self.image_std, "tokens": tokens, "state": state,
                "relation": relation}

    def action_targets(self, action, tokens, state):
        """Raw action chunks (B, K, 11) from observed tokens (B, T, D) and states (B, 11) -> what the flow is
        trained to produce: in the action frame, normalised, g binarised for the binary variant, f zeroed for
        the baselines (its loss weight is 0 there too)."""
        action = self.to_action_frame(action.to(self.image_mean.dtype), self.action_origin(tokens, state))
        if self.config.variant == "binary":
            action[..., GRASP] = (action[..., GRASP] > self.config.binary_threshold).to(action.dtype)
        normalised = self.action.normalise(action)
        if self.config.variant != "force":
            normalised[..., FORCE] = 0.0
        return normalised

    def postprocess(self, normalised, tokens, state):
        """Network output (B, K, 11) for observed tokens (B, T, D) and states (B, 11) -> executable actions in
        the base frame: g clipped to [0, 1] (thresholded to 0 / 1 for the binary variant), f >= 0 (0 for the
        baselines). r6D is left to Gram-Schmidt at execution."""
        action = self.from_action_frame(self.action.unnormalise(normalised), self.action_origin(tokens, state))
        grasp = action[..., GRASP].clamp(0.0, 1.0)
        if self.config.variant == "binary":
            grasp = (grasp > self.config.binary_threshold).to(action.dtype)
        action[..., GRASP] = grasp
        action[..., FORCE] = action[..., FORCE].clamp_min(0.0) if self.config.variant == "force" else 0.0
        return action
