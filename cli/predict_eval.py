"""``sinav predict-eval``: accuracy and calibration of the Kalman predictor on real trajectories."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sinav.cli.reports import emit

if TYPE_CHECKING:
    from sinav.prediction import PredictionConfig, Recording, Trajectory
    from sinav.prediction.evaluation import KalmanMetrics
    from sinav.prediction.scenes import Scenes

NAME = "predict-eval"
HELP = (
    "evaluate a pedestrian predictor (Kalman or interaction) against constant velocity on "
    "ETH/UCY data (ADE, FDE, 95-percent ellipse coverage, NLL, by crowd density)"
)

NOISE_MODES = ("split", "others", "self", "config")


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the command's options."""
    parser.add_argument(
        "--data",
        required=True,
        metavar="PATH",
        help="trajectory file, sequence folder with obsmat.txt, or a bundled sequence name "
        "(seq_eth, seq_hotel, zara01)",
    )
    parser.add_argument(
        "--format",
        default="auto",
        choices=["auto", "obsmat", "sgan"],
        help="file format (default: auto by column count)",
    )
    parser.add_argument("--obs", type=int, default=8, help="observed steps per window (default 8)")
    parser.add_argument(
        "--pred", type=int, default=12, help="predicted steps per window (default 12)"
    )
    parser.add_argument(
        "--dt",
        type=float,
        default=None,
        metavar="SECONDS",
        help="seconds per annotated step (default: derived from the data for obsmat, from an "
        "obsmat.txt beside an sgan file, else 0.4 s with a warning)",
    )
    parser.add_argument(
        "--model",
        default="kalman",
        choices=["kalman", "interaction"],
        help="predictor to score: 'kalman' (default, each person alone) or 'interaction' "
        "(online intent learning, crowd simulated jointly); the interaction model is also "
        "compared with the Kalman predictor and CV on the same windows",
    )
    parser.add_argument(
        "--noise",
        default=None,
        choices=NOISE_MODES,
        help="where the noise parameters (and the interaction priors) come from: 'split' "
        "(kalman default) k-fold cross-fitting by time on this data, each block scored with "
        "noise fitted on the others; 'others' (interaction default: leave-one-sequence-out) "
        "fit on the other bundled sequences; 'self' fit on the evaluated data itself "
        "(in-sample); 'config' PredictionConfig defaults or --accel-psd/--measurement-std",
    )
    parser.add_argument("--folds", type=int, default=2, help="folds for --noise split (default 2)")
    parser.add_argument(
        "--objective",
        default="innovation",
        choices=["innovation", "forecast"],
        help="likelihood maximised by the noise fit (default innovation)",
    )
    parser.add_argument(
        "--motion-model",
        default=None,
        choices=["velocity_random_walk", "white_noise_acceleration"],
        help="process-noise model (default: PredictionConfig's, velocity_random_walk)",
    )
    parser.add_argument(
        "--accel-psd", type=float, default=None, help="q [m^2/s^3] for --noise config"
    )
    parser.add_argument(
        "--measurement-std", type=float, default=None, help="measurement std [m] for --noise config"
    )
    parser.add_argument(
        "--max-windows",
        type=int,
        default=None,
        help="score only N evenly spaced windows (quick checks)",
    )
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def _resolve(data: str) -> tuple[Path, str | None]:
    """Return the path to load and the bundled sequence name it is (if any)."""
    from sinav.data import BUNDLED_SEQUENCES, dataset_dir

    path = Path(data)
    if not path.exists() and data in BUNDLED_SEQUENCES:
        return dataset_dir(data), data
    for name in BUNDLED_SEQUENCES:
        folder = dataset_dir(name).resolve()
        resolved = path.resolve()
        if resolved == folder or resolved.parent == folder:
            return path, name
    return path, None


def _trajectories(recording: Recording) -> list[Trajectory]:
    return sorted(recording.trajectories(min_length=2), key=lambda t: (t.frames[0], t.id))


def _check_long_enough(recording: Recording, obs: int, pred: int) -> None:
    """Refuse data without one window, saying why (instead of failing deep inside)."""
    lengths = [len(t) for t in recording.trajectories()]
    longest = max(lengths, default=0)
    if longest < obs + pred:
        raise ValueError(
            f"{recording.source}: no pedestrian is annotated in {obs} + {pred} = {obs + pred} "
            f"consecutive steps (the longest track has {longest}); use a longer recording or "
            "smaller --obs/--pred"
        )


def _check_args(args: argparse.Namespace) -> str:
    """Validate the options; return the noise mode."""
    if args.obs < 2 or args.pred < 1:
        raise ValueError(
            f"--obs must be >= 2 and --pred >= 1; got --obs {args.obs} --pred {args.pred}"
        )
    if args.max_windows is not None and args.max_windows < 1:
        raise ValueError(f"--max-windows must be >= 1; got {args.max_windows}")
    noise = args.noise or ("others" if args.model == "interaction" else "split")
    if noise != "config" and (args.accel_psd is not None or args.measurement_std is not None):
        raise ValueError("--accel-psd and --measurement-std need --noise config")
    if args.model == "interaction" and noise == "split":
        raise ValueError(
            "--model interaction fits on whole sequences: use --noise others (default, "
            "leave-one-sequence-out), self or config"
        )
    return noise


def _other_sequences(bundled: str | None, dt: float) -> tuple[list[str], list[Recording]]:
    from sinav.data import BUNDLED_SEQUENCES, dataset_dir
    from sinav.prediction import load_recording

    names = [name for name in BUNDLED_SEQUENCES if name != bundled]
    recordings = []
    for name in names:
        other = load_recording(dataset_dir(name))
        if abs(other.step_dt - dt) > 1e-9:
            raise ValueError(
                f"--noise others: bundled {name} has {other.step_dt} s steps; the data has {dt} s"
            )
        recordings.append(other)
    return names, recordings


def run(args: argparse.Namespace) -> int:
    """Load the data, choose the noise, evaluate, print a table or JSON."""
    return emit(evaluate_report(args), as_json=args.json, table=_print_table)


def evaluate_report(args: argparse.Namespace) -> dict[str, Any]:
    """Load the data, choose the noise and evaluate: the report ``--json`` prints."""
    from sinav.prediction import load_recording

    noise = _check_args(args)
    path, bundled = _resolve(args.data)
    recording = load_recording(path, format=args.format, dt=args.dt)
    _check_long_enough(recording, args.obs, args.pred)
    if args.model == "interaction":
        report = _run_interaction(args, noise, recording, bundled)
    else:
        report = _run_kalman(args, noise, recording, bundled)
    report["data"] = str(recording.source)
    report["format"] = recording.format
    report["dt_source"] = recording.dt_source
    report["noise_mode"] = noise
    report["model"] = args.model
    return report


def _kalman_base(args: argparse.Namespace) -> PredictionConfig:
    import dataclasses

    from sinav.prediction import PredictionConfig

    base = PredictionConfig()
    if args.motion_model is not None:
        base = dataclasses.replace(base, motion_model=args.motion_model)
    return base


def _run_kalman(
    args: argparse.Namespace, noise: str, recording: Recording, bundled: str | None
) -> dict[str, Any]:
    import dataclasses

    from sinav.prediction import evaluate, evaluate_cross_fitted, fit_noise

    base = _kalman_base(args)
    trajectories = _trajectories(recording)
    dt = recording.step_dt
    common: dict[str, Any] = {"obs": args.obs, "pred": args.pred, "max_windows": args.max_windows}
    in_sample = False
    if noise == "split":
        result = evaluate_cross_fitted(
            trajectories, dt=dt, folds=args.folds, base=base, objective=args.objective, **common
        )
    elif noise == "config":
        config, source, overridden = _config_noise(args, base)
        in_sample = bundled is not None and not overridden
        result = evaluate(trajectories, dt=dt, config=config, noise_source=source, **common)
    else:
        if noise == "self":
            training, names, in_sample = trajectories, ["the evaluated data (in-sample)"], True
        else:
            names, others = _other_sequences(bundled, dt)
            training = [t for other in others for t in _trajectories(other)]
        fit = fit_noise(
            training,
            dt,
            motion_model=base.motion_model,
            objective=args.objective,
            obs=args.obs,
            pred=args.pred,
            initial_velocity_std=base.initial_velocity_std,
        )
        result = evaluate(
            trajectories,
            dt=dt,
            config=fit.to_config(base),
            noise_source=f"{args.objective} fit on {' + '.join(names)}",
            **common,
        )
        result = dataclasses.replace(result, noise=({**result.noise[0], **fit.as_dict()},))
    report = result.as_dict()
    report["in_sample"] = in_sample
    return report


def _config_noise(
    args: argparse.Namespace, base: PredictionConfig
) -> tuple[PredictionConfig, str, bool]:
    import dataclasses

    overrides: dict[str, float] = {}
    if args.accel_psd is not None:
        overrides["accel_psd"] = args.accel_psd
    if args.measurement_std is not None:
        overrides["measurement_std"] = args.measurement_std
    source = (
        "command-line values"
        if overrides
        else "PredictionConfig defaults (fit once on all bundled sequences)"
    )
    return dataclasses.replace(base, **overrides), source, bool(overrides)


def _scene_subset(scenes: Scenes, max_windows: int | None) -> Scenes:
    """Evenly spaced scenes holding about ``max_windows`` scored windows (all when None)."""
    if max_windows is None or max_windows >= scenes.windows:
        return scenes
    per_scene = scenes.scored.sum(axis=1)
    count = max(1, int(round(scenes.history.shape[0] * max_windows / scenes.windows)))
    rows = np.unique(np.linspace(0, per_scene.shape[0] - 1, count).round().astype(np.int64))
    return scenes.subset(rows)


def _run_interaction(
    args: argparse.Namespace, noise: str, recording: Recording, bundled: str | None
) -> dict[str, Any]:
    from sinav.prediction import fit_noise
    from sinav.prediction.evaluation import fit_interaction, score_scenes
    from sinav.prediction.scenes import build_scenes

    base = _kalman_base(args)
    scenes = build_scenes(recording, obs=args.obs, pred=args.pred)
    scored = _scene_subset(scenes, args.max_windows)
    fitted_on: list[str]
    fit_record: dict[str, Any]
    if noise == "config":
        kf_config, _, _ = _config_noise(args, base)
        params = kf_config.interaction
        fitted_on = []
        fit_record = {"source": "PredictionConfig defaults (fit once on all bundled sequences)"}
        in_sample = bundled is not None
    else:
        if noise == "self":
            fitted_on, training = ["the evaluated data (in-sample)"], [recording]
        else:
            fitted_on, training = _other_sequences(bundled, recording.step_dt)
        training_scenes = [build_scenes(r, obs=args.obs, pred=args.pred) for r in training]
        interaction_fit = fit_interaction(training_scenes)
        params = interaction_fit.params
        noise_fit = fit_noise(
            [t for r in training for t in _trajectories(r)],
            recording.step_dt,
            motion_model=base.motion_model,
            objective=args.objective,
            obs=args.obs,
            pred=args.pred,
            initial_velocity_std=base.initial_velocity_std,
        )
        kf_config = noise_fit.to_config(base)
        fit_record = {"interaction": interaction_fit.as_dict(), "kalman": noise_fit.as_dict()}
        in_sample = noise == "self"
    scores = score_scenes(scored, params=params, kf_config=kf_config)
    kf = scores.kf
    return {
        "windows": scores.windows,
        "kf": _metrics_dict(kf),
        "cv": {
            "ade": scores.cv.ade,
            "fde": scores.cv.fde,
            "ade_by_step": list(scores.cv.ade_by_step),
        },
        "interaction": _metrics_dict(scores.interaction),
        "by_density": scores.by_density,
        "obs": args.obs,
        "pred": args.pred,
        "dt": recording.step_dt,
        "protocol": (
            "leave-one-sequence-out: interaction priors and Kalman noise fitted on "
            + (" + ".join(fitted_on) if fitted_on else "nothing (config defaults)")
            + f"; scored on {bundled or recording.source}"
        ),
        "fitted_on": fitted_on,
        "scored": bundled or str(recording.source),
        "noise": [
            {
                "source": "interaction priors",
                **params.as_dict(),
                "motion_model": kf_config.motion_model,
                "accel_psd": kf_config.accel_psd,
                "measurement_std": kf_config.measurement_std,
                "initial_velocity_std": kf_config.initial_velocity_std,
            }
        ],
        "fit": fit_record,
        "in_sample": in_sample,
    }


def _metrics_dict(metrics: KalmanMetrics) -> dict[str, Any]:
    return {
        "ade": metrics.ade,
        "fde": metrics.fde,
        "coverage95": metrics.coverage95,
        "nll": metrics.nll,
        "ade_by_step": list(metrics.ade_by_step),
        "coverage_by_step": list(metrics.coverage_by_step),
    }


def _print_table(report: dict[str, Any]) -> None:
    kf, cv = report["kf"], report["cv"]
    timing = f"{report['format']}, dt {report['dt']} s, {report['dt_source']}"
    print(f"data      {report['data']} ({timing})")
    print(f"protocol  obs {report['obs']}, pred {report['pred']}, {report['windows']} windows")
    print(f"noise     {report['protocol']}{' [IN-SAMPLE]' if report['in_sample'] else ''}")
    for entry in report["noise"]:
        print(
            f"          q {entry['accel_psd']:.4g} m^2/s^3, r {entry['measurement_std']:.3g} m, "
            f"v0 {entry['initial_velocity_std']:.3g} m/s ({entry['motion_model']})"
        )
    print(f"{'':12}{'ADE [m]':>10}{'FDE [m]':>10}{'cov95':>8}{'NLL':>8}")
    rows = [("kalman", kf)]
    if "interaction" in report:
        rows.insert(0, ("interaction", report["interaction"]))
    for name, metrics in rows:
        print(
            f"{name:12}{metrics['ade']:10.4f}{metrics['fde']:10.4f}"
            f"{metrics['coverage95']:8.3f}{metrics['nll']:8.3f}"
        )
    print(f"{'const-vel':12}{cv['ade']:10.4f}{cv['fde']:10.4f}{'-':>8}{'-':>8}")
    if "interaction" in report:
        steps = " ".join(f"{value:.3f}" for value in report["interaction"]["coverage_by_step"])
        print(f"coverage by step (interaction): {steps}")
        for label, entry in report["by_density"].items():
            if entry["windows"]:
                print(
                    f"density {label:>4} ({entry['windows']:5d} windows): ADE interaction "
                    f"{entry['interaction']['ade']:.3f}, kalman {entry['kf']['ade']:.3f}, "
                    f"CV {entry['cv']['ade']:.3f}"
                )
