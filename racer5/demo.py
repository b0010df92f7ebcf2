"""``racer5 demo``: the main job on the built-in default (sweep, compare, report.md), composed here at the top."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

from racer5.acquisition.config import load_config
from racer5.acquisition.info import describe
from racer5.acquisition.runner import run_sweep
from racer5.learn.compare import run_compare
from racer5.learn.errors import LearnError
from racer5.learn.train import TrainConfig


def run_demo(
    out: str | Path,
    preset: str = "demo",
    workers: int = 2,
    epochs: int = 10,
    seed: int = 0,
    force: bool = False,
) -> Path:
    out = Path(out)
    report = out / "report.md"
    if report.exists() and not force:
        raise LearnError(f"{report} exists; pass --force to overwrite the demo in {out}")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    config = load_config(preset=preset, seed=seed)
    log = out / "sweep.h5"
    print(f"1/3 sweep ({preset} preset, {config.mode}, {workers} workers) -> {log}")
    result = run_sweep(config, log, workers=workers, force=True)
    t_sweep = time.perf_counter() - t0
    info = describe(log)
    print(f"    {result.n_samples} samples, {result.n_episodes} episodes in {t_sweep:.1f} s")
    print("2/3 compare: three architectures with and without scaling, single NN without joint 6")
    t1 = time.perf_counter()
    rows = run_compare(
        [str(log)], out, replace(TrainConfig(), epochs=epochs, seed=seed), log=lambda s: print("    " + s)
    )
    t_compare = time.perf_counter() - t1
    print(f"3/3 report -> {report}")
    best = min((r for r in rows if r["split"] == "sample"), key=lambda r: r["final_test_mse_truth"])
    by_name = {r["experiment"]: r for r in rows}
    held_out = by_name.get("cascade-scaled-episode-split")
    generalisation = (
        "Holding out whole episodes instead of shuffled samples raises the cascade NN's final MSE vs "
        f"truth from {by_name['cascade-scaled']['final_test_mse_truth']:.4g} "
        f"to {held_out['final_test_mse_truth']:.4g}: "
        "the paper's shuffled split scores interpolation between neighbouring samples of the same moves."
        if held_out and "cascade-scaled" in by_name
        else ""
    )
    text = [
        "# racer5 demo report",
        "",
        f"A {preset} sweep of the simulated Racer-5 ({config.mode}, seed {seed}), then the paper's "
        "experiments on it. Every number below was measured in this run.",
        "",
        "## The data",
        "",
        f"- {info['samples']} samples ({info['duration_s']:.0f} s of robot time at "
        f"{1 / config.sample_period:.0f} Hz), {info['episodes']} episodes, {info['segments']} single-joint moves",
        f"- joint groups {info['joint_groups']}, speed levels {info['speed_levels']} of each joint's maximum, "
        f"payload {info['payload_kg']} kg",
        f"- sweep time {t_sweep:.1f} s with {workers} workers; training all models {t_compare:.1f} s",
        "",
        "## Table 2 of the paper, reproduced",
        "",
        (out / "results.md").read_text(),
        f"Best against the noise-free truth (shuffled split): **{best['experiment']}** "
        f"(final test MSE vs truth {best['final_test_mse_truth']:.4g}).",
        "",
        generalisation,
        "",
        "MSE against the *measured* torque cannot reach zero: the sensor noise is in the targets. "
        "The MSE against the truth is what a dynamics model is for. The physics baselines use "
        "the same measured inputs: even the exact rigid-body model misses friction and the deadzone "
        "and sees lagged accelerations, which is what the networks learn to absorb.",
        "",
        "## Figures",
        "",
        "![Actual and predicted torque](actual_vs_predicted.png)",
        "",
        "![MSE per epoch](mse_per_epoch.png)",
        "",
        "![Error versus speed](error_vs_speed.png)",
        "",
        f"Checkpoints are in `{out / 'models'}`; load one with "
        "`racer5.TorquePredictor.load(DIR).predict(q, qd, qdd)` or `racer5 predict`.",
        "",
    ]
    report.write_text("\n".join(text))
    return report
