"""Running a trained policy: `PolicyRunner` turns one observation into an action chunk, `ChunkExecutor` turns
chunks into actions at any rate on policy time (receding horizon, optional temporal ensembling).

Policy time is the caller's clock of the task: it advances with real time while the policy runs and stands
still while the force controller holds the policy (ForceControllerState.policy_paused) or while the caller
holds it for bad input; the executor never reads a clock itself.

Chunk timing: a chunk predicted from the observation at policy time t0 holds a_{t0+1/fps} .. a_{t0+K/fps}
(episode actions are the gripper at the next frame). Between t0 and the first step the executor moves from
where the previous chunk was at t0 (or the observed state for the first chunk), so re-planning never jumps.
Positions, r6D, g and f are interpolated linearly between steps (g is held step-wise for the binary variant)
and the rotation is re-orthonormalised by Gram-Schmidt (forceband_retarget.rotations.from_r6d).
"""
import numpy as np

from forceband_retarget.rotations import from_r6d, to_r6d

from forceband_policy.configuration import ACTION_DIM, GRASP, ROTATION_6D


NOISE_SCALE = 0.0
"""Default scale of the flow's starting noise at inference (PolicyRunner.noise_scale): 0, one deterministic
chunk per observation. Sampled chunks (1) carry the demonstrations' step-to-step spread in f, and closed loop
the policy reads back the force it asked for, so that spread walks the grip set-point down until the object
slips. Measured on the reduced Table-2 set (30 demonstrations, table2_small_policy.yaml, 1500 steps, the 40
layouts of sim-eval --trials 20), noise 1 -> 0: force on EMG2Force's labels 6 -> 18 and 5 -> 11 picked and
placed (training seeds 0, 1), on true forces 17 -> 26 and 22 -> 26, without the force token 2 -> 7, binary
8 -> 11, continuous 0 -> 1; the planned f's step-to-step change during the carry 1.25 -> 0.51 N
(forceband_policy/README.md, "Execution")."""
NOISE_SCALE_RULE = "noise_scale must be a finite number >= 0"


def valid_noise_scale(value) -> bool:
    """The one check of a noise scale (PolicyRunner, policy_node's parameter, sim-eval --noise-scale)."""
    return bool(np.isfinite(value) and value >= 0)


SCENE_ROTATION_TOLERANCE_DEG = 2.0
"""How far a scene's T_base_scene rotation may differ from the training episodes' (calibration noise)."""


class PolicyError(RuntimeError):
    """The policy cannot give a safe action for this input (non-finite or wrongly shaped observation, or a
    non-finite output): the caller holds its last safe action."""


def orthonormalise(actions: np.ndarray) -> np.ndarray:
    """(..., 11) actions with their r6D replaced by the nearest rotation's (Gram-Schmidt)."""
    actions = np.array(actions, dtype=np.float64)
    try:
        actions[..., ROTATION_6D] = to_r6d(from_r6d(actions[..., ROTATION_6D]))
    except ValueError as error:
        raise PolicyError(f"the policy's rotation is unusable: {error}") from None
    return actions


class PolicyRunner:
    """A policy checkpoint ready for inference on the CPU (or `device`).

    predict_chunk(image uint8 (H, W, 3), tokens (entities, 23), state (11,), past_state (11,) or None) -> (K, 11)
    float64 actions [p; r6D (orthonormal); g; f] in the base frame; past_state is the state observed
    history_steps frames earlier in policy time (ChunkExecutor.past_state; None: no earlier observation yet, the
    current state stands in for it); raises PolicyError for a non-finite or misshapen input
    and never returns a non-finite action. `variant` / `token_layout` refuse a checkpoint that does not fit
    (CheckpointError). Noise is drawn from a generator seeded with `seed`, so a run is reproducible.

    noise_scale multiplies the Gaussian noise the flow starts from: 1 samples the learned chunk distribution, 0
    integrates deterministically from its centre, between the two narrows the samples toward it."""

    def __init__(self, checkpoint, variant: str = None, token_layout: dict = None, seed: int = 0, device: str = "cpu",
                 noise_scale: float = NOISE_SCALE):
        import torch

        from forceband_policy import checkpoint as checkpoint_io

        loaded = checkpoint if isinstance(checkpoint, checkpoint_io.PolicyCheckpoint) else \
            checkpoint_io.load(checkpoint, variant=variant, token_layout=token_layout)
        if variant is not None and loaded.variant != variant:
            raise checkpoint_io.CheckpointError(f"a {loaded.variant!r} policy was given, a {variant!r} one is "
                                                "asked for")
        self.checkpoint = loaded
        self.device = torch.device(device)
        self.policy = loaded.policy.to(self.device).eval()
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        self.noise_scale = noise_scale
        config = loaded.config
        self.image_shape = (config.image_height, config.image_width, 3)
        self.token_shape = (loaded.num_tokens, loaded.token_layout["token_dim"])

    @property
    def noise_scale(self) -> float:
        return self._noise_scale

    @noise_scale.setter
    def noise_scale(self, value: float):
        if not valid_noise_scale(value):
            raise ValueError(f"{NOISE_SCALE_RULE}, got {value}")
        self._noise_scale = float(value)

    @property
    def variant(self) -> str:
        return self.checkpoint.variant

    @property
    def fps(self) -> int:
        return self.checkpoint.fps

    @property
    def chunk_size(self) -> int:
        return self.checkpoint.config.chunk_size

    @property
    def n_action_steps(self) -> int:
        return self.checkpoint.config.n_action_steps

    @property
    def history_steps(self) -> int:
        return self.checkpoint.config.history_steps

    @property
    def objects(self) -> list:
        """Objects of the training episodes (empty when the episodes did not name them)."""
        return list(self.checkpoint.objects)

    def check_scene(self, T_base_scene) -> None:
        """Refuses (CheckpointError) a scene whose T_base_scene turns the scene frame into the base frame
        otherwise than the training episodes' did: the policy reads tokens in the scene frame and the state in
        the base frame, and object-relative chunks (action_positions: object) are turned between the two with
        the training rotation."""
        from scipy.spatial.transform import Rotation

        from forceband_policy.checkpoint import CheckpointError

        trained = self.policy.processor.rotation_base_scene.double().cpu().numpy()
        here = np.asarray(T_base_scene, dtype=float)[:3, :3]
        angle_deg = float(np.degrees(Rotation.from_matrix(trained.T @ here).magnitude()))
        if angle_deg > SCENE_ROTATION_TOLERANCE_DEG:
            raise CheckpointError(
                f"the scene's T_base_scene is turned {angle_deg:.1f} deg from the one the policy's episodes were "
                "retargeted with: fix T_base_scene in scene.yaml, or retarget the demonstrations with this "
                "scene and retrain the policy")

    def _checked(self, name: str, value, shape, dtype=None):
        value = np.asarray(value)
        if value.shape != shape:
            raise PolicyError(f"{name} must have shape {shape}, got {value.shape}")
        if dtype is not None and value.dtype != dtype:
            raise PolicyError(f"{name} must be {np.dtype(dtype).name}, got {value.dtype}")
        if dtype is None and not np.isfinite(value).all():
            raise PolicyError(f"{name} holds NaN or inf")
        return value

    def predict_chunk(self, image, tokens, state, past_state=None) -> np.ndarray:
        import torch

        image = self._checked("image", image, self.image_shape, np.uint8)
        tokens = self._checked("tokens", tokens, self.token_shape).astype(np.float32)
        state = self._checked("state", state, (ACTION_DIM,)).astype(np.float32)
        past_state = state if past_state is None else \
            self._checked("earlier state", past_state, (ACTION_DIM,)).astype(np.float32)
        noise = self.noise_scale * torch.randn((1, self.chunk_size, ACTION_DIM), generator=self.generator,
                                               device=self.device)
        with torch.inference_mode():
            chunk = self.policy.predict(torch.from_numpy(np.ascontiguousarray(image))[None].to(self.device),
                                        torch.from_numpy(tokens)[None].to(self.device),
                                        torch.from_numpy(state)[None].to(self.device),
                                        torch.from_numpy(past_state)[None].to(self.device), noise)
        chunk = chunk[0].double().cpu().numpy()
        if not np.isfinite(chunk).all():
            raise PolicyError("the policy produced a non-finite action chunk")
        return orthonormalise(chunk)


class ChunkExecutor:
    """Receding-horizon execution of action chunks on policy time (see the module docstring).

    needs_chunk(t): true when no chunk is loaded or n_action_steps of the newest one have passed;
    add_chunk(chunk, t0, state): a chunk predicted from the observation at policy time t0 (state = the
    observed [p; r6D; g; f], the starting point of the first chunk, kept as the history);
    past_state(t): the state observed history_steps frames before t (at an earlier re-plan; None before there
    is one); action_at(t) -> (11,) float64.
    step(t, observe) does all of it with `observe() -> (image, tokens, state)` and the runner.

    temporal_ensemble_coeff (ACT): None executes the newest chunk; a value m averages every stored chunk
    that covers t with weights exp(-m * i), i = 0 for the oldest."""

    def __init__(self, runner=None, fps: float = None, chunk_size: int = None, n_action_steps: int = None,
                 binary_grasp: bool = None, temporal_ensemble_coeff: float = None, history_steps: int = None):
        self.runner = runner
        self.fps = float(fps if fps is not None else runner.fps)
        self.chunk_size = int(chunk_size if chunk_size is not None else runner.chunk_size)
        self.n_action_steps = int(n_action_steps if n_action_steps is not None else runner.n_action_steps)
        self.binary_grasp = bool(binary_grasp if binary_grasp is not None else
                                 (runner is not None and runner.variant == "binary"))
        if not (self.fps > 0 and 1 <= self.n_action_steps <= self.chunk_size):
            raise ValueError(f"fps {self.fps} must be > 0 and n_action_steps {self.n_action_steps} within "
                             f"1..chunk_size {self.chunk_size}")
        self.temporal_ensemble_coeff = temporal_ensemble_coeff
        self.history_s = int(history_steps if history_steps is not None else
                             (runner.history_steps if runner is not None else 0)) / self.fps
        self._chunks = []   # (times (K + 1,), actions (K + 1, 11)) oldest first
        self._observed = []   # (policy time, state) of the re-plans, oldest first

    def reset(self):
        self._chunks = []
        self._observed = []

    def past_state(self, policy_time_s: float):
        """The state observed at the newest re-plan at least history_s before policy_time_s, or None."""
        earlier = [state for t, state in self._observed if t <= policy_time_s - self.history_s + 1e-6]
        return earlier[-1] if earlier else None

    @property
    def replan_time(self) -> float:
        """Policy time at which the newest chunk has run its n steps (-inf without a chunk)."""
        if not self._chunks:
            return -np.inf
        return self._chunks[-1][0][0] + self.n_action_steps / self.fps

    def needs_chunk(self, policy_time_s: float) -> bool:
        return policy_time_s >= self.replan_time - 1e-9

    def add_chunk(self, chunk, policy_time_s: float, state=None):
        chunk = np.asarray(chunk, dtype=np.float64)
        if chunk.shape != (self.chunk_size, ACTION_DIM) or not np.isfinite(chunk).all():
            raise PolicyError(f"a chunk must be finite with shape ({self.chunk_size}, {ACTION_DIM}), got {chunk.shape}")
        if self._chunks:
            start = self.action_at(policy_time_s)
        elif state is not None:
            start = orthonormalise(self._checked_state(state))
        else:
            start = chunk[0]
        times = policy_time_s + np.arange(self.chunk_size + 1) / self.fps
        self._chunks.append((times, np.vstack([start, chunk])))
        if state is not None:
            self._observed.append((policy_time_s, self._checked_state(state)))
            self._observed = [(t, s) for t, s in self._observed if t > policy_time_s - 2 * self.history_s - 1e-6]
        horizon = self.chunk_size if self.temporal_ensemble_coeff is not None else 1
        self._chunks = self._chunks[-horizon:]

    @staticmethod
    def _checked_state(state):
        state = np.asarray(state, dtype=np.float64)
        if state.shape != (ACTION_DIM,) or not np.isfinite(state).all():
            raise PolicyError(f"state must be finite with shape ({ACTION_DIM},)")
        return state

    def _interpolate(self, times, actions, t):
        t = min(max(t, times[0]), times[-1])
        upper = min(int(np.searchsorted(times, t, side="right")), len(times) - 1)
        lower = max(upper - 1, 0)
        span = times[upper] - times[lower]
        weight = 0.0 if span <= 0 else (t - times[lower]) / span
        action = (1 - weight) * actions[lower] + weight * actions[upper]
        if self.binary_grasp:
            action[GRASP] = actions[lower][GRASP] if weight < 1.0 else actions[upper][GRASP]
        return action

    def action_at(self, policy_time_s: float) -> np.ndarray:
        if not self._chunks:
            raise PolicyError("no chunk yet: call add_chunk (or step) first")
        if self.temporal_ensemble_coeff is None:
            times, actions = self._chunks[-1]
            action = self._interpolate(times, actions, policy_time_s)
        else:
            covering = [c for c in self._chunks if c[0][0] <= policy_time_s <= c[0][-1]] or self._chunks[-1:]
            weights = np.exp(-self.temporal_ensemble_coeff * np.arange(len(covering)))
            action = sum(w * self._interpolate(times, actions, policy_time_s)
                         for w, (times, actions) in zip(weights, covering)) / weights.sum()
            if self.binary_grasp:
                action[GRASP] = float(action[GRASP] > 0.5)
        return orthonormalise(action)

    def step(self, policy_time_s: float, observe) -> np.ndarray:
        """The action at policy_time_s, re-planning first when due: observe() -> (image, tokens, state)."""
        if self.needs_chunk(policy_time_s):
            image, tokens, state = observe()
            self.add_chunk(self.runner.predict_chunk(image, tokens, state, self.past_state(policy_time_s)),
                           policy_time_s, state)
        return self.action_at(policy_time_s)
