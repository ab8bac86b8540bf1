"""A tiny synthetic pick task for the policy tests: the gripper moves from a random start to a random object
and closes on it, so a chunk depends on the observation (the object token) and on where the episode is."""
import numpy as np
import pytest

from forceband_retarget.episodes import Episode, EpisodeWriter
from forceband_retarget.rotations import make_pose, to_r6d
from forceband_retarget.tokens import TOKEN_LAYOUT, build_tokens

from forceband_policy.configuration import PolicyConfig

FPS = 10


def tiny_config(**changes) -> PolicyConfig:
    settings = dict(chunk_size=8, n_action_steps=4, history_steps=4, cnn_channels=[8, 16, 16, 16], d_model=32,
                    heads=2, context_layers=0, decoder_layers=1, feedforward=64, dropout=0.0, batch_size=16, steps=20,
                    warmup_steps=5, learning_rate=3e-3, log_every=5, checkpoint_every=10, threads=1, device="cpu")
    settings.update(changes)
    return PolicyConfig(**settings)


def make_episode(rng, length: int = 20, invalid=()) -> Episode:
    object_xy = rng.uniform(-0.2, 0.2, 2)
    start = np.array([*rng.uniform(-0.2, 0.2, 2), 0.25])
    goal = np.array([*object_xy, 0.05])
    progress = np.clip(np.arange(length + 1) / (0.7 * length), 0.0, 1.0)[:, None]
    position = start + progress * (goal - start)
    grasp = np.where(progress[:, 0] >= 1.0, 0.2, 1.0)
    force = np.where(progress[:, 0] >= 1.0, 6.0, 0.0)
    rotation = np.diag([1.0, -1.0, -1.0])
    hand = make_pose(np.broadcast_to(rotation, (length + 1, 3, 3)), position)
    pose = np.concatenate([position, np.broadcast_to(to_r6d(rotation), (length + 1, 6)), grasp[:, None],
                           force[:, None]], axis=1).astype(np.float32)
    object_pose = make_pose(np.eye(3), [*object_xy, 0.05])
    target_pose = make_pose(np.eye(3), [0.3, 0.3, 0.0])
    tokens = build_tokens(hand[:length], grasp[:length], force[:length],
                          [("object", object_pose), ("target", target_pose)])
    images = np.zeros((length, 96, 128, 3), np.uint8)
    column, row = int(64 + object_xy[0] * 200), int(48 + object_xy[1] * 150)
    images[:, row - 4:row + 4, column - 4:column + 4] = (200, 40, 40)
    valid = np.ones(length, bool)
    valid[list(invalid)] = False
    return Episode(images=images, tokens=tokens, state=pose[:length], action=pose[1:length + 1],
                   force_window=np.repeat(force[:length, None], 25, axis=1).astype(np.float32), valid=valid,
                   task="pick the ketchup", metadata={"object": "ketchup", "user": "test"})


def write_episode_set(path, episodes: int = 4, length: int = 20, seed: int = 0):
    rng = np.random.default_rng(seed)
    with EpisodeWriter(path, fps=FPS, token_layout=TOKEN_LAYOUT, scene={}) as writer:
        for _ in range(episodes):
            writer.add(make_episode(rng, length))
    return path


@pytest.fixture(scope="session")
def episode_set_path(tmp_path_factory):
    return write_episode_set(tmp_path_factory.mktemp("policy") / "episodes")


@pytest.fixture(scope="session")
def toy():
    """The helpers above for the test modules (pytest's importlib mode does not let them import conftest)."""
    import types

    return types.SimpleNamespace(tiny_config=tiny_config, make_episode=make_episode,
                                 write_episode_set=write_episode_set, FPS=FPS)


@pytest.fixture(scope="session", autouse=True)
def _one_thread():
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def tiny_checkpoint(episode_set_path, tmp_path_factory):
    """A force policy trained for a few steps on the tiny episode set (objects: ketchup)."""
    from forceband_retarget.episodes import EpisodeSet

    from forceband_policy.data import Frames
    from forceband_policy.train import train

    path = tmp_path_factory.mktemp("checkpoint") / "force.pt"
    train(Frames.from_episode_set(EpisodeSet(episode_set_path)), tiny_config(steps=5), path, FPS, TOKEN_LAYOUT,
          quiet=True)
    return path
