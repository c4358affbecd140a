"""Write an animation of one UnderactuatedFinger-v0 episode (runs in seconds).

    python examples/render_episode.py [--out results/examples] [--seed 0]

The finger closes on an unknown object with a slow tendon ramp, then holds the
reference force with a PI loop on the measured fingertip force (a scripted
policy, not a funnel: those come with the controllers). The env takes a frame
50 times per simulated second (``render_mode="rgb_array_list"``, ``render_fps``)
and the frames are written as a GIF that plays in real time (20 ms a frame),
plus the last frame as a PNG.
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

env = gym.make(
    "UnderactuatedFinger-v0", task="full", render_mode="rgb_array_list", render_fps=50
)
obs, info = env.reset(seed=args.seed)
tension = 0.5
for _ in range(3000):  # 3 s of the 5 s episode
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
    if terminated or truncated:
        break
frames = env.render()  # every frame since the reset: 50 per simulated second

out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)
images = [Image.fromarray(frame) for frame in frames]
images[0].save(
    out / "episode.gif",
    save_all=True,
    append_images=images[1:],
    duration=round(1000 / env.metadata["render_fps"]),  # [ms] a frame: real time
    loop=0,
)
images[-1].save(out / "episode_last_frame.png")
print(
    f"{len(frames)} frames, phase at the end: {info['phase']}, "
    f"ended: {info['termination_reason'] or 'time limit'}"
)
print(f"written {out / 'episode.gif'} and {out / 'episode_last_frame.png'}")
