"""GIFs of closed-loop rollouts: [current image | waypoint image | goal image] per decision step.

On point-mass tasks the current panel also shows the path so far (white), the planned waypoint's
recorded position (yellow) and the goal (green ring of the 0.04 success radius); the text line under
the title gives the step, the distance to the goal, and the waypoints the stuck escape has banned.
Every panel is upscaled `scale`× with nearest-neighbour so the 64 px images stay crisp.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


class RolloutRecorder:
    def __init__(self, env, goal_img: np.ndarray, goal_state, scale: int = 3, title: str = ""):
        self.env, self.goal_img, self.goal_state = env, goal_img, np.asarray(goal_state)
        self.scale, self.title = int(scale), title
        self.frames: list[np.ndarray] = []
        self.path: list[np.ndarray] = []
        self.draw_xy = hasattr(env, "world_to_pixel")

    def add(self, obs: np.ndarray, state, wp_img: np.ndarray | None, wp_state=None, text: str = "") -> None:
        from PIL import Image, ImageDraw

        s = self.scale
        up = lambda im: Image.fromarray(np.ascontiguousarray(im)).resize((im.shape[1] * s, im.shape[0] * s), Image.NEAREST)
        blank = np.zeros_like(obs)
        cur, wp, goal = up(obs), up(wp_img if wp_img is not None else blank), up(self.goal_img)
        if self.draw_xy:
            self.path.append(np.asarray(state)[:2])
            px = lambda xy: tuple((self.env.world_to_pixel(np.asarray(xy)[:2]) * s).tolist())
            d = ImageDraw.Draw(cur)
            if len(self.path) > 1:
                d.line([px(p) for p in self.path], fill=(255, 255, 255), width=1)
            g = px(self.goal_state)
            r = float(self.env.world_to_pixel(np.array([0.04, 0]))[0] - self.env.world_to_pixel(np.zeros(2))[0]) * s
            d.ellipse([g[0] - r, g[1] - r, g[0] + r, g[1] + r], outline=(60, 220, 60), width=2)
            if wp_state is not None:
                w = px(wp_state)
                d.rectangle([w[0] - 3, w[1] - 3, w[0] + 3, w[1] + 3], outline=(255, 230, 0), width=2)
        W, H = cur.width, cur.height
        top = 26  # two text lines: the title, then this step's text (under the current panel)
        canvas = Image.new("RGB", (3 * W + 8, H + top), (20, 20, 20))
        for k, im in enumerate((cur, wp, goal)):
            canvas.paste(im, (k * (W + 4), top))
        d = ImageDraw.Draw(canvas)
        d.text((2, 1), self.title, fill=(230, 230, 230))
        d.text((2, 13), text, fill=(230, 230, 230))
        d.text((W + 6, 1), "waypoint", fill=(255, 230, 0))
        d.text((2 * W + 10, 1), "goal", fill=(60, 220, 60))
        self.frames.append(np.asarray(canvas))

    def save(self, path, fps: int = 8) -> Path | None:
        if not self.frames:
            return None
        import imageio.v2 as imageio

        from eval.common import atomic_write_bytes
        import io
        buf = io.BytesIO()
        frames = self.frames + [self.frames[-1]] * fps  # hold the last frame for a second
        imageio.mimsave(buf, frames, format="GIF", duration=1.0 / fps, loop=0)
        return atomic_write_bytes(path, buf.getvalue())
