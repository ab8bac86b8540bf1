"""Training samples from an episode set: (observation at frame i, action chunk a_i .. a_{i+K-1}, mask).

A sample starts only on a valid frame. Chunk steps past the episode's end (padded with the last action) and
steps on invalid frames are masked out of the loss, as LeRobot's `action_is_pad`. Batches are drawn from
(seed, step, rank), so a resumed run draws exactly what an uninterrupted one would have.
"""
import functools
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch.nn import functional as F

from forceband_retarget.episodes import IMAGE_KEY

from forceband_policy.configuration import ACTION_DIM, GRASP, POSITION, PolicyConfig
from forceband_policy.processor import demonstrated_grip, perturb_state, turn_about_object


class EpisodeDataError(ValueError):
    """Episodes the policy cannot be trained on (empty, wrong shapes, non-finite values in valid frames)."""


@dataclass
class Frames:
    """Every frame of a set concatenated: images (N, H, W, 3) uint8, tokens (N, T, D), state and action
    (N, 11), valid (N,), episode_end (N,) = the index one past the last frame of the frame's episode. The
    episode indices derived from valid and episode_end are computed once (they do not change after loading)."""
    images: np.ndarray
    tokens: np.ndarray
    state: np.ndarray
    action: np.ndarray
    valid: np.ndarray
    episode_end: np.ndarray
    objects: list
    rotation_base_scene: np.ndarray = None
    """(3, 3) rotation of T_base_scene (tokens are in the scene frame, state and actions in the base frame);
    None: the identity."""
    frame_objects: np.ndarray = None
    """(N,) the object of each frame's episode ('' where the set does not name it)."""

    @classmethod
    def from_episodes(cls, episodes: list, objects: list = (), rotation_base_scene=None) -> "Frames":
        """episodes: dicts with IMAGE_KEY, observation.tokens, observation.state, action, valid arrays; objects:
        each episode's object name, in the same order (or none)."""
        if not episodes:
            raise EpisodeDataError("no episodes to train on")
        if objects and len(objects) != len(episodes):
            raise EpisodeDataError(f"{len(objects)} object names for {len(episodes)} episodes")
        ends, names, total = [], [], 0
        for index, episode in enumerate(episodes):
            total += len(episode["valid"])
            ends.append(np.full(len(episode["valid"]), total))
            names.append(np.full(len(episode["valid"]), objects[index] if objects else "", dtype=object))
        frames = cls(images=np.concatenate([e[IMAGE_KEY] for e in episodes]),
                     tokens=np.concatenate([e["observation.tokens"] for e in episodes]).astype(np.float32),
                     state=np.concatenate([e["observation.state"] for e in episodes]).astype(np.float32),
                     action=np.concatenate([e["action"] for e in episodes]).astype(np.float32),
                     valid=np.concatenate([e["valid"] for e in episodes]).astype(bool),
                     episode_end=np.concatenate(ends), objects=sorted(set(objects) - {""}),
                     rotation_base_scene=np.eye(3) if rotation_base_scene is None else
                     np.asarray(rotation_base_scene, dtype=float)[:3, :3], frame_objects=np.concatenate(names))
        frames._check()
        return frames

    @classmethod
    def from_episode_set(cls, episode_set, progress: bool = False) -> "Frames":
        from tqdm import tqdm

        episodes = [episode_set.frames(i) for i in tqdm(range(len(episode_set)), desc="decode episodes",
                                                         disable=not progress, leave=False)]
        objects = [row.get("object") or "" for row in episode_set.episodes]
        scene = episode_set.info.get("scene") or {}
        return cls.from_episodes(episodes, objects, scene.get("T_base_scene"))

    def _check(self):
        n = len(self.valid)
        if self.images.ndim != 4 or self.images.shape[-1] != 3 or self.images.dtype != np.uint8:
            raise EpisodeDataError(f"images must be uint8 (N, H, W, 3), got {self.images.dtype} {self.images.shape}")
        for name in ("state", "action"):
            value = getattr(self, name)
            if value.shape != (n, ACTION_DIM):
                raise EpisodeDataError(f"{name} must be (N, {ACTION_DIM}) [p; r6D; g; f], got {value.shape}")
        if self.tokens.ndim != 3 or len(self.tokens) != n:
            raise EpisodeDataError(f"tokens must be (N, entities, dim), got {self.tokens.shape}")
        valid = self.valid
        for name in ("tokens", "state", "action"):
            value = getattr(self, name)[valid]
            if not np.isfinite(value).all():
                raise EpisodeDataError(f"{name} holds NaN or inf in frames marked valid: fix the episode set")
        if not valid.any():
            raise EpisodeDataError("no valid frame in the episodes: nothing to train on")

    @property
    def starts(self) -> np.ndarray:
        return np.flatnonzero(self.valid)

    def with_binary_grasp(self, binary_threshold: float) -> "Frames":
        """A copy whose action g is 0 (close) where the demonstrated hand grips its object at the action's frame
        (the next one) and 1 (open) elsewhere: the binary baseline's targets (processor.demonstrated_grip)."""
        closed = demonstrated_grip(self.tokens, self.frame_objects, self.valid, binary_threshold)
        following = np.minimum(np.arange(len(self.valid)) + 1, self.episode_end - 1)
        action = self.action.copy()
        action[:, GRASP] = np.where(closed[following], 0.0, 1.0)
        return replace(self, action=action)

    @functools.cached_property
    def episode_begin(self) -> np.ndarray:
        """(N,) the index of the first frame of each frame's episode."""
        ends = np.unique(self.episode_end)
        return np.concatenate([[0], ends])[np.searchsorted(ends, self.episode_end)]

    @functools.cached_property
    def episode_first_valid(self) -> np.ndarray:
        """(N,) the first valid frame of each frame's episode (its first frame if none is valid)."""
        frame = np.arange(len(self.valid))
        next_valid = np.minimum.accumulate(np.where(self.valid, frame, len(frame))[::-1])[::-1]
        begin = self.episode_begin
        return np.where(next_valid[begin] < self.episode_end, next_valid[begin], begin)

    @functools.cached_property
    def _newest_valid(self) -> np.ndarray:
        """(N,) the newest valid frame at or before each frame (-1 where there is none)."""
        return np.maximum.accumulate(np.where(self.valid, np.arange(len(self.valid)), -1))

    def sample_starts(self, lead_in_motion_m: float) -> np.ndarray:
        """Valid frames less each episode's idle lead-in: the frames before the one preceding the first valid
        action this far (m) from the episode's first valid state (PolicyConfig.lead_in_motion_m)."""
        keep = self.valid.copy()
        if lead_in_motion_m > 0:
            rest = self.state[self.episode_first_valid, POSITION]
            moving = self.valid & (np.linalg.norm(self.action[:, POSITION] - rest, axis=1) > lead_in_motion_m)
            for start in np.unique(self.episode_begin):
                end = self.episode_end[start]
                moved = np.flatnonzero(moving[start:end])
                keep[start:start + max(0, (moved[0] if len(moved) else end - start) - 1)] = False
        return np.flatnonzero(keep)

    def past_index(self, index: np.ndarray, steps: int) -> np.ndarray:
        """(B,) frames -> (B,) the frames whose state the policy sees as `steps` earlier (PolicyConfig.
        history_steps): the newest valid frame at most `steps` before, in the same episode; where the episode
        has none that early, its first valid frame (the hand at rest where it starts, as the robot at its
        first re-plan, where the earlier state is the current one)."""
        index = np.asarray(index)
        if steps <= 0:
            return index
        begin = self.episode_begin[index]
        past = self._newest_valid[np.maximum(index - steps, begin)]
        return np.where(past >= begin, past, self.episode_first_valid[index])

    def chunk(self, index: np.ndarray, chunk_size: int):
        """(B,) start frames -> (actions (B, K, 11), mask (B, K))."""
        steps = index[:, None] + np.arange(chunk_size)[None, :]
        inside = steps < self.episode_end[index][:, None]
        steps = np.minimum(steps, self.episode_end[index][:, None] - 1)
        return self.action[steps], inside & self.valid[steps]


class ChunkSampler:
    """Deterministic training batches of (images, tokens, state, past state, chunk, mask) as torch tensors, the
    turn augmentation (processor.turn_about_object, by up to config.turn_augmentation_deg) and then the approach
    and carry perturbations (processor.perturb_state) applied. The image is not turned: the camera stands where
    it stands, so the turned samples teach the network to take the scene's geometry from the tokens."""

    def __init__(self, frames: Frames, config: PolicyConfig):
        self.frames = frames
        self.config = config
        self.starts = frames.sample_starts(config.lead_in_motion_m)

    def batch(self, step: int, batch_size: int, rank: int = 0) -> dict:
        rng = np.random.default_rng([self.config.seed, step, rank])
        index = np.sort(rng.choice(self.starts, size=batch_size, replace=len(self.starts) < batch_size))
        action, mask = self.frames.chunk(index, self.config.chunk_size)
        f = self.frames
        tokens, state = f.tokens[index], f.state[index]
        past_state = f.state[f.past_index(index, self.config.history_steps)]
        limit = np.radians(self.config.turn_augmentation_deg)
        if limit > 0:
            tokens, state, action, past_state = turn_about_object(
                tokens, state, action, f.rotation_base_scene, rng.uniform(-limit, limit, len(index)), past_state)
        tokens, state, past_state = perturb_state(tokens, state, past_state, f.rotation_base_scene, self.config, rng)
        return {"image": torch.from_numpy(f.images[index]), "tokens": torch.from_numpy(tokens),
                "state": torch.from_numpy(state), "past_state": torch.from_numpy(past_state),
                "action": torch.from_numpy(action), "mask": torch.from_numpy(mask)}


def make_augmentation(config: PolicyConfig, generator: torch.Generator):
    """Training-only image transform on [0, 1] images (B, 3, H, W): random shifts of up to shift_px pixels
    (replicated border, DrQ-style) and brightness / contrast / saturation jitter, drawn from `generator`."""
    if not config.augment:
        return None

    def augment(image):
        batch, _, height, width = image.shape
        device = image.device

        def factor(amount):
            return 1.0 + (torch.rand(batch, 1, 1, 1, generator=generator) * 2 - 1).to(device) * amount

        if config.shift_px:
            pad = config.shift_px
            padded = F.pad(image, (pad, pad, pad, pad), mode="replicate")
            shifts = torch.randint(0, 2 * pad + 1, (batch, 2), generator=generator).tolist()
            image = torch.stack([padded[b, :, dy:dy + height, dx:dx + width] for b, (dy, dx) in enumerate(shifts)])
        image = image * factor(config.brightness)
        mean = image.mean(dim=(1, 2, 3), keepdim=True)
        image = (image - mean) * factor(config.contrast) + mean
        grey = (0.299 * image[:, 0:1] + 0.587 * image[:, 1:2] + 0.114 * image[:, 2:3])
        image = (image - grey) * factor(config.saturation) + grey
        return image.clamp(0.0, 1.0)

    return augment
