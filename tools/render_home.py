"""Render the Racer-5 at its home pose to docs/racer5_home.png (headless: MUJOCO_GL=egl or osmesa)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import matplotlib.image
import mujoco

from racer5.sim.robot import asset_path


def main(out: str = "docs/racer5_home.png") -> None:
    model = mujoco.MjModel.from_xml_path(str(asset_path("scene.xml")))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, height=720, width=960) as renderer:
        renderer.update_scene(data, camera="front")
        pixels = renderer.render()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    matplotlib.image.imsave(out, pixels)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:])
