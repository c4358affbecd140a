"""Write an animation of one UnderactuatedFinger-v0 episode (runs in seconds).

    python examples/render_episode.py [--out results/examples] [--seed 0]

The finger closes on an unknown object with a slow tendon ramp, then holds the
reference force with a PI loop on the measured fingertip force (a scripted
policy, not a funnel: those come with the controllers). Frames are taken 50 times
per simulated second and written as a GIF, plus the last frame as a PNG.
"""

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
from PIL import Image

import funnelgrasp  # noqa: F401  (registers UnderactuatedFinger-v0)

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="results/examples", help="output folder")
parser.add_argument("--seed", type=int, default=0, help="seed of the object and noise")
args = parser.parse_args()

env = gym.make("UnderactuatedFinger-v0", task="full", render_mode="rgb_array")
obs, info = env.reset(seed=args.seed)
FPS = 50  # frames per simulated second in the GIF (the env renders every step)
every = round(env.metadata["render_fps"] / FPS)
frames = [env.render()]
tension = 0.5
for step in range(3000):
    error = obs[3] - obs[2]  # reference minus measured force [N]
    if obs[5]:  # approach phase: ramp the tension slowly
        tension += 1e-3
        action = tension
    else:  # then a PI loop on the measured force
        tension = float(np.clip(tension + 0.02 * error, 0.0, 10.0))
        action = tension + 2.0 * error
    obs, reward, terminated, truncated, info = env.step(
        np.array([action], dtype=np.float32)
    )
    if step % every == 0:
        frames.append(env.render())
    if terminated or truncated:
        break
frames.append(env.render())

out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)
images = [Image.fromarray(frame) for frame in frames]
images[0].save(
    out / "episode.gif",
    save_all=True,
    append_images=images[1:],
    duration=1000 // env.metadata["render_fps"],
    loop=0,
)
images[-1].save(out / "episode_last_frame.png")
print(
    f"{len(frames)} frames, phase at the end: {info['phase']}, "
    f"ended: {info['termination_reason'] or 'time limit'}"
)
print(f"written {out / 'episode.gif'} and {out / 'episode_last_frame.png'}")
