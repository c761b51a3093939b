"""Command line: thin wrappers over library calls."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from lpac_physics import __version__
from lpac_physics.atomic import strict_json, write_text_atomic
from lpac_physics.config import (
    BACKENDS,
    CONTROLLER_NAMES,
    ConfigError,
    Scenario,
    load_scenario,
    use_field_file,
)
from lpac_physics.errors import MissingPackageError
from lpac_physics.interrupts import interrupted_exit, interrupts_outside_imports, is_interrupt
from lpac_physics.parallel import EXECUTORS, ParallelMap, make_parallel_map
from lpac_physics.policy.threads import (
    request_thread_invariant_products,
    start_numba_keeping_torch_threads,
)
from lpac_physics.viz.figures import FIGURE_FORMATS


def _scenario_with_overrides(args: argparse.Namespace) -> Scenario:
    from lpac_physics.world import loaders

    scenario = load_scenario(args.scenario)
    changes: dict[str, object] = {}
    if args.controller:
        changes["run.controllers"] = tuple(args.controller)
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.steps is not None:
        changes["run.steps"] = args.steps
    if getattr(args, "backend", None) is not None:
        changes["run.backend"] = args.backend
    if getattr(args, "reference_compat", False):
        changes["control.reference_compat"] = True
    if args.idf is not None:
        path = Path(args.idf).resolve()
        loaders.grid_shape(path)  # fail now on a file that is not a grid, before its data
        scenario = use_field_file(scenario, "idf_file", str(path))
    if args.positions is not None:
        path = Path(args.positions).resolve()
        count = len(loaders.load_positions(path))
        changes.update({"robots.positions_file": str(path), "robots.count": count})
    return scenario.replace(**changes) if changes else scenario


def cmd_run(args: argparse.Namespace) -> int:
    from lpac_physics.sim.experiment import iter_scenario
    from lpac_physics.sim.outputs import summary_table, write_run
    from lpac_physics.sim.runner import ControllerResult
    from lpac_physics.viz.figures import plot_run
    from lpac_physics.viz.session import live_view_line, open_viz

    scenario = _scenario_with_overrides(args)
    out = Path(args.out) if args.out else Path("runs") / scenario.name
    _check_run_folder(out, args.force)
    results: list[ControllerResult] = []
    with open_viz(args.viewer, args.record) as viz:
        if viz is not None and viz.web_url and not args.quiet:
            print(f"viewer: open {viz.web_url} (serving on this machine only)", flush=True)
        observer = viz.observer if viz is not None else None
        # written after each controller, so Ctrl-C keeps the finished ones and the steps done
        # of the one it stopped (complete = false)
        for result in iter_scenario(scenario, progress=_progress(args), observer=observer,
                                    interruptible=True):  # fmt: skip
            results.append(result)
            complete = len(results) == len(scenario.run.controllers) and not result.interrupted
            write_run(out, scenario, results, plot_run, complete=complete)
            if result.interrupted:
                raise KeyboardInterrupt
        if viz is not None and viz.web_url and sys.stdin.isatty() and sys.stdout.isatty():
            _hold_viewer(viz.web_url)
    if viz is not None and viz.live is not None and not args.quiet:
        live = viz.live
        print(live_view_line(live.frames, live.frames_on_cpu, live.loop_loss_fraction,
                             viz.observer.step_fraction))
    if viz is not None and viz.recorder is not None and not args.quiet:
        print("replay: " + ", ".join(str(p) for p in viz.recorder.written))
    if not args.quiet:
        print(summary_table(results))
        print(f"wrote {out}/summary.json, cost.csv, cost.png, scenario.toml")
    return 0


def _check_run_folder(out: Path, force: bool) -> None:
    """``run``'s output folder may be new, empty, or (with --force) hold an earlier run."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file; name a folder (it is created if missing)")
    if (out / "summary.json").exists() and not force:
        raise ValueError(f"{out} holds the results of an earlier run (summary.json); pass --force "
                         "to replace them, or choose another --out")  # fmt: skip


def _hold_viewer(url: str) -> None:
    """Keep serving the last scene until Enter or Ctrl-C (interactive runs only)."""
    print(f"run done; the viewer at {url} shows the last controller: Enter or Ctrl-C to quit")
    try:
        input()
    except (KeyboardInterrupt, EOFError):
        pass


def _progress(args: argparse.Namespace) -> bool | None:
    return False if args.quiet else None


def cmd_generate(args: argparse.Namespace) -> int:
    from lpac_physics.learning.dataset import GenerationSpec, generate

    scenario = _scenario_with_overrides(args)
    optional = {"episode": args.episode, "converged_samples": args.converged_samples}
    spec = GenerationSpec(
        worlds=args.worlds, seed=args.seed_base, every=args.every, driver=args.driver,
        expert_mix=args.expert_mix, **{k: v for k, v in optional.items() if v is not None},
    )  # fmt: skip
    report = generate(args.out, scenario, spec, _parallel_map(args), _progress(args))
    if not args.quiet:
        print(
            f"{report.generated} worlds generated ({report.worlds} in {args.out}), "
            f"{report.samples} samples in {report.seconds:.1f} s "
            f"({report.samples_per_s:.1f} samples/s)"
        )
    return 0


def cmd_data(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from lpac_physics.learning.dataset import (
        agreement_by_step,
        at_comm_range_dataset,
        dataset_stats,
        load_dataset,
        until_converged_dataset,
    )

    copies = args.until_converged + (args.comm_range_m is not None)
    if copies > 1:
        raise ValueError("give one of --until-converged and --comm-range-m (one copy per call)")
    if bool(copies) != bool(args.out):
        raise ValueError("--until-converged and --comm-range-m write a copy: give one of them "
                         "and --out DST")  # fmt: skip
    if args.until_converged:
        stats = until_converged_dataset(args.data, args.out)
    elif args.comm_range_m is not None:
        stats = at_comm_range_dataset(args.data, args.out, args.comm_range_m)
    else:
        stats = dataset_stats(load_dataset(args.data))
    agreement = agreement_by_step(args.out or args.data)
    if args.json:
        print(json.dumps({**asdict(stats), "agreement": [asdict(a) for a in agreement]}))
        return 0
    print(f"{args.out or args.data}: {stats.samples} samples of {stats.worlds} worlds; "
          f"converged {100 * stats.converged_share:.1f} % of samples, zero labels "
          f"{100 * stats.zero_label_share:.1f} % of robots, label RMS "
          f"{stats.label_rms_mps:.2f} m/s, {stats.duplicate_samples} duplicated states")
    if agreement:
        print("the driver against the expert's labels, by control step:")
        for a in agreement:
            print(f"  steps {a.first:>3}-{a.last - 1:<3}  cosine {a.cosine:+.3f}  moving where "
                  f"the expert rests {100 * a.moving_at_rest:5.1f} %  ({a.robots} robot-samples)")
    return 0


def _training_bf16(precision: str, device: str | None) -> bool:
    from lpac_physics.policy.inference import cpu_has_fast_bf16

    if precision != "auto":
        return precision == "bf16"
    return (device or "cpu").startswith("cuda") or cpu_has_fast_bf16()


def cmd_policy(args: argparse.Namespace) -> int:
    from lpac_physics.policy.policy_file import load_policy, save_policy, with_stop_speed

    policy = load_policy(args.policy)
    changing = args.stop_speed is not None or args.remove_bias is not None
    if changing and not args.out:
        raise ValueError("--stop-speed and --remove-bias write a copy: give it a path with "
                         "--out OUT.pt")  # fmt: skip
    if args.out and not changing:
        raise ValueError("--out needs a change to write: --stop-speed M/S or --remove-bias DATA")
    if args.remove_bias is not None:
        from lpac_physics.learning.dataset import load_dataset
        from lpac_physics.learning.equivariance import remove_bias_measured_on

        bias, count = remove_bias_measured_on(policy, load_dataset(args.remove_bias),
                                              args.bias_samples)  # fmt: skip
        policy.info["symmetry_bias_removed"].update(data=str(args.remove_bias), why=args.why)
        print(f"removed a constant {bias[0]:+.4f}, {bias[1]:+.4f} m/s (x, y; the network's "
              f"frame) measured on {count} samples of {args.remove_bias}")
    if args.stop_speed is not None:
        policy = with_stop_speed(policy, args.stop_speed)
        history = list(policy.info.get("stop_speed_history", []))
        history.append({"stop_speed_mps": args.stop_speed, "from": str(args.policy),
                        "why": args.why})  # fmt: skip
        policy.info = {**policy.info, "stop_speed_history": history}
    if changing:
        save_policy(policy, args.out)
    params = sum(p.numel() for p in policy.model.parameters())
    summary = {
        "file": str(args.out or args.policy),
        "architecture": policy.model.config.to_dict(),
        "parameters": params,
        "window_cells": policy.window_cells,
        "action_mean_mps": list(policy.action_mean),
        "action_std_mps": list(policy.action_std),
        "stop_speed_mps": policy.stop_speed_mps,
        "info": policy.info,
    }
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
    else:
        for key in ("file", "parameters", "window_cells", "action_mean_mps", "action_std_mps",
                    "stop_speed_mps"):  # fmt: skip
            print(f"{key:>16}: {summary[key]}")
        print(f"{'architecture':>16}: {summary['architecture']}")
        print(f"{'info keys':>16}: {', '.join(sorted(policy.info)) or '-'}")
    return 0


def cmd_policy_import(args: argparse.Namespace) -> int:
    from lpac_physics.policy import coveragecontrol
    from lpac_physics.policy.maps import MapSpec
    from lpac_physics.policy.policy_file import save_policy

    state = coveragecontrol.load_state_dict(args.state_dict)
    window = MapSpec.window_cells if args.window_cells is None else args.window_cells
    policy = coveragecontrol.from_coveragecontrol(state, window, args.state_dict)
    if args.why:
        policy.info["why"] = args.why
    save_policy(policy, args.out)
    if not args.quiet:
        c = policy.model.config
        print(f"wrote {args.out}: {policy.model.num_parameters():,} parameters, K = {c.hops}, "
              f"{c.gnn_layers} graph filters of {c.gnn_width}")
    return 0


def cmd_policy_export(args: argparse.Namespace) -> int:
    from lpac_physics.policy import coveragecontrol
    from lpac_physics.policy.policy_file import load_policy, save_atomic

    state = coveragecontrol.to_coveragecontrol(load_policy(args.policy))
    save_atomic({k: v.contiguous() for k, v in state.items()}, Path(args.out))
    if not args.quiet:
        print(f"wrote {args.out}: a CoverageControl LPAC state_dict of {len(state)} tensors")
    return 0


# ``lpac-physics policy import ...`` and ``policy export ...`` are parsers of their own
POLICY_ACTIONS = {"import": "policy import", "export": "policy export"}


def cmd_train(args: argparse.Namespace) -> int:
    from lpac_physics.learning.allocator import retain_freed_memory
    from lpac_physics.learning.dataset import missing_worlds
    from lpac_physics.learning.train import Trainer, TrainSpec
    from lpac_physics.policy.model import LPACConfig

    retain_freed_memory()
    start_numba_keeping_torch_threads(args.threads or None)  # holds through the maps' kernels
    layout = {"head": args.head, "position_offset": args.position_offset}
    architecture = LPACConfig(
        hops=args.hops, neighbour_maps=not args.no_neighbour_maps, positions=not args.no_positions,
        **{k: v for k, v in layout.items() if v is not None},
    )  # fmt: skip
    if args.init and architecture == LPACConfig():
        architecture = None  # take the initial policy's
    given = {
        "epochs": args.epochs, "batch_samples": args.batch, "lr": args.lr,
        "weight_decay": args.weight_decay, "warmup_steps": args.warmup_steps,
        "final_lr_fraction": args.final_lr_fraction, "ema_decay": args.ema_decay,
        "mode": args.mode, "cached_copies": args.cached_copies, "device": args.device,
    }  # fmt: skip
    spec = TrainSpec(
        symmetries=not args.no_symmetries, bf16=_training_bf16(args.precision, args.device),
        seed=args.seed,
        max_samples=args.max_samples, save_epochs=args.save_epochs, cosine=not args.no_cosine,
        **{k: v for k, v in given.items() if v is not None},
    )  # fmt: skip
    trainer = Trainer(args.data, args.out, spec, architecture, init_policy=args.init,
                      init_cnn=args.init_cnn, features_dir=args.features_cache,
                      recompute_batchnorm=args.recompute_cnn_batchnorm)  # fmt: skip
    for root in args.data:  # an interrupted generation trains, but not without a word
        if missing := missing_worlds(root):
            print(f"lpac-physics: warning: {root} lacks {len(missing)} of its worlds (e.g. "
                  f"world {missing[0]}); finish it with the same `lpac-physics generate`",
                  file=sys.stderr)  # fmt: skip
    if not args.quiet:
        print(
            f"training {trainer.model.num_parameters():,} parameters on "
            f"{len(trainer.train_samples)} samples ({len(trainer.train_worlds)} worlds), "
            f"validating on {len(trainer.val_samples)}"
            + (
                f"; resuming at epoch {trainer.epoch + 1}, batch {trainer.batch_in_epoch}"
                if trainer.epoch or trainer.batch_in_epoch
                else ""
            )
        )
    history = trainer.run(_progress(args), after_epoch=_plot_losses)
    if not args.quiet:
        for h in history:
            print(
                f"epoch {h.epoch:>3}: train {h.train_loss:.4f}  val {h.val_loss:.4f}  "
                f"{h.samples_per_s:.1f} samples/s"
            )
        print(f"best policy: {Path(args.out) / 'best.pt'}")
    return 0


def _plot_losses(trainer: Any) -> None:
    """After each epoch: ``losses.png`` from the trainer's history (``losses.csv``)."""
    from lpac_physics.viz.figures import plot_losses

    history = trainer.history
    plot_losses([h.epoch for h in history], [h.train_loss for h in history],
                [h.val_loss for h in history], trainer.out_dir / "losses.png")  # fmt: skip


def cmd_eval(args: argparse.Namespace) -> int:
    from lpac_physics.sim.evaluation import eval_table, evaluate
    from lpac_physics.viz.figures import write_eval_figures

    scenario = _scenario_with_overrides(args)
    out = Path(args.out) if args.out else Path("runs") / f"eval-{scenario.name}"
    report = evaluate(
        out, scenario, args.worlds, args.seed_base, _parallel_map(args),
        _progress(args), args.paired_against,
    )  # fmt: skip
    write_eval_figures(report, out)
    if not args.quiet:
        print(eval_table(report))
        print(f"wrote {out}/eval.json, eval.csv, cost.png, best_count.png, observed.png")
    return 0


def _parallel_map(args: argparse.Namespace) -> ParallelMap:
    return make_parallel_map(args.workers, args.executor, args.ray_address)


def cmd_sweep(args: argparse.Namespace) -> int:
    from lpac_physics.sim.sweep import load_sweep, run_sweep
    from lpac_physics.viz.figures import write_sweep_figures
    from lpac_physics.viz.results_page import SWEEP_COPY

    spec = load_sweep(args.sweep)
    if args.worlds is not None:
        if args.worlds < 1:
            raise ConfigError(f"--worlds {args.worlds}: give 1 or more worlds a cell")
        spec = dataclasses.replace(spec, worlds=args.worlds)
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{Path(args.sweep).stem}"
    report = run_sweep(out, spec, _parallel_map(args), _progress(args))
    write_text_atomic(out / SWEEP_COPY, Path(args.sweep).read_text(encoding="utf-8"))
    figures = write_sweep_figures(report, out)
    if not args.quiet:
        names = ", ".join(p.name for p in figures)
        print(f"{len(spec.cells)} cells x {spec.worlds} worlds: wrote {out}/sweep.json, "
              f"sweep.csv{', ' + names if names else ''}")  # fmt: skip
    return 0


def cmd_results(args: argparse.Namespace) -> int:
    from lpac_physics.viz.results_page import write_results_page

    intro = Path(args.intro).read_text(encoding="utf-8") if args.intro else ""
    page = write_results_page([Path(f) for f in args.folders], Path(args.out), intro)
    if not args.quiet:
        print(f"wrote {page} ({len(args.folders)} sweeps; figures in {page.parent / 'results'})")
    return 0


def cmd_points(args: argparse.Namespace) -> int:
    import numpy as np

    from lpac_physics.world.street_points import street_grid_points

    low, high = args.counts
    if not 1 <= low <= high:
        raise ValueError(f"--counts {low} {high}: need 1 <= LOW <= HIGH")
    if args.cities < 1:
        raise ValueError(f"--cities {args.cities}: need at least 1")
    out = Path(args.out)
    paths = [out / f"city-{i:02d}.csv" for i in range(args.cities)]
    taken = [p for p in paths if p.exists()]
    if taken:
        raise ValueError(f"{taken[0]} exists; delete the files or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    for i, path in enumerate(paths):
        rng = np.random.default_rng([args.seed, i])
        count = int(round(np.exp(rng.uniform(np.log(low), np.log(high)))))
        points = street_grid_points(rng, count, args.size_m)
        head = (f"# street-grid city {i} of `lpac-physics points --cities {args.cities} --seed "
                f"{args.seed} --size-m {args.size_m:g} --counts {low} {high}`: {count} "
                "signal positions in metres (lpac_physics/world/street_points.py)\nx,y\n")
        rows = "".join(f"{x:.2f},{y:.2f}\n" for x, y in points)
        write_text_atomic(path, head + rows)
    print(f"wrote {len(paths)} cities to {out} ({low}-{high} points each, {args.size_m:g} m)")
    return 0


def cmd_figures(args: argparse.Namespace) -> int:
    from lpac_physics.sim.eval_report import load_eval
    from lpac_physics.viz.figures import write_eval_figures

    curves = load_eval(args.eval_dir)
    out = Path(args.out) if args.out else Path(args.eval_dir)
    written = write_eval_figures(curves, out, args.format or ("png",))
    print(f"wrote {', '.join(str(p) for p in written)}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from lpac_physics import bench

    if args.scaling:
        print(bench.scaling_markdown(bench.scaling(repeats=args.repeats)))
        return 0
    if args.policy is not None:
        from lpac_physics.learning import policy_bench

        figures = policy_bench.lpac_figures(args.repeats, args.policy or None)
        figures.update(policy_bench.datagen_figures())
        figures.update(policy_bench.train_figures())
    else:
        figures = bench.paper_setting(repeats=args.repeats)
    if args.json:
        print(json.dumps(figures))
    else:
        for key, value in figures.items():
            print(f"{key:>24}: {value:.4g}")
    return 0


def cmd_schema(args: argparse.Namespace) -> int:
    from lpac_physics.schema_doc import schema_markdown, update_block

    table = schema_markdown()
    if args.update is None:
        print(table, end="")
    else:
        changed = update_block(Path(args.update), table)
        print(f"{args.update}: schema table {'updated' if changed else 'already current'}")
    return 0


def _mavlink_common(args: argparse.Namespace, scenario: Scenario) -> dict[str, Any]:
    """The bridge/driver settings both commands share: home (default: the scenario's GeoJSON
    origin if it has one, else PX4 SITL's), bind, port offset, signing key."""
    from lpac_physics.mavlink import px4
    from lpac_physics.mavlink.codec import load_signing_key
    from lpac_physics.mavlink.coordinates import GeoOrigin

    if args.home:
        home = GeoOrigin.parse(args.home)
    elif scenario.world.geo_origin_lat_lon:
        home = GeoOrigin(*scenario.world.geo_origin_lat_lon, px4.DEFAULT_HOME[2])
    else:
        home = GeoOrigin(*px4.DEFAULT_HOME)
    key = load_signing_key(args.signing_key) if args.signing_key else None
    return {"home": home, "bind": args.bind, "port_offset": args.port_offset, "signing_key": key}


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt inside the block (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def cmd_serve(args: argparse.Namespace) -> int:
    from lpac_physics.mavlink import px4
    from lpac_physics.mavlink.server import ServerStats, build_server
    from lpac_physics.mavlink.settings import ServeConfig

    scenario = load_scenario(args.scenario)
    config = ServeConfig(speed=args.speed, gcs=not args.no_gcs, first_instance=args.instance,
                         duration_s=float("inf") if args.duration is None else args.duration,
                         **_mavlink_common(args, scenario))  # fmt: skip
    server = build_server(scenario, config)
    live = not args.quiet and sys.stderr.isatty()

    def status(stats: ServerStats) -> None:
        sys.stderr.write("\r" + stats.line()[:160].ljust(160))
        sys.stderr.flush()

    with server:
        if not args.quiet:
            api = [config.api_ports(i) for i in range(server.swarm.num_robots)]
            ids = server.system_ids
            print(f"serving {len(ids)} PX4 vehicles (system ids {ids[0]}-{ids[-1]}) on "
                  f"{config.bind}:{px4.port_ranges([p[0] for p in api])}, sending to "
                  f"{config.remote_host}:{px4.port_ranges([p[1] for p in api])}; speed "
                  f"{config.speed:g}x; Ctrl-C stops", flush=True)  # fmt: skip
        try:
            with _sigterm_as_interrupt():  # a service manager's stop ends it as Ctrl-C does
                server.run(on_status=status if live else None)
        except (KeyboardInterrupt, SystemError) as err:
            if not is_interrupt(err):
                raise
        stats = server.stats()
    if live:
        sys.stderr.write("\n")
    if args.stats:
        Path(args.stats).write_text(strict_json(stats.to_json(), indent=1) + "\n")
    if not args.quiet:
        print(stats.line())
    return 0


def cmd_fly(args: argparse.Namespace) -> int:
    from lpac_physics.mavlink.driver import fly_scenario
    from lpac_physics.mavlink.settings import FlyConfig
    from lpac_physics.sim.outputs import summary_table, write_run
    from lpac_physics.viz.figures import plot_run

    scenario = load_scenario(args.scenario)
    if args.seed is not None:
        scenario = scenario.replace(seed=args.seed)
    config = FlyConfig(vehicles=args.vehicles, ready_timeout_s=args.ready_timeout,
                       **_mavlink_common(args, scenario))  # fmt: skip
    steps = scenario.run.steps if args.steps is None else args.steps
    result, driver = fly_scenario(scenario, args.controller, config, steps,
                                  progress=False if args.quiet else None)  # fmt: skip
    done = len(result.normalized_cost) - 1
    scenario = scenario.replace(**{"run.steps": done, "run.controllers": (args.controller,)})
    out = Path(args.out) if args.out else Path("runs") / f"fly-{scenario.name}"
    write_run(out, scenario, [result], plot_run, flown_by="mavlink", vehicles=args.vehicles,
              late_commands=driver.late_commands, skipped_periods=driver.skipped_periods,
              interrupted=driver.interrupted)  # fmt: skip
    if not args.quiet:
        print(summary_table([result]))
        print(f"wrote {out}/summary.json, cost.csv, cost.png, scenario.toml")
    if driver.interrupted:
        return interrupted_exit()
    return 0


def _add_mavlink_parsers(sub: argparse._SubParsersAction) -> None:
    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("scenario", help="scenario TOML (its world, robots and rates)")
        p.add_argument("--bind", default="127.0.0.1",
                       help="local address (default 127.0.0.1: this machine only)")
        p.add_argument("--port-offset", type=int, default=0,
                       help="added to every PX4 SITL port (14540/14580/18570/14550)")
        p.add_argument("--home", metavar="LAT,LON,ALT",
                       help="geodetic position of the world origin (default PX4 SITL's "
                       "47.397742,8.545594,488, or the scenario's world.geo_origin_lat_lon)")
        p.add_argument("--signing-key", metavar="FILE",
                       help="MAVLink 2 signing key (64 hex digits); unsigned input is ignored")
        p.add_argument("--quiet", action="store_true", help="no progress or report")

    serve = sub.add_parser("serve", help="MuJoCo drones as PX4 vehicles on MAVLink (UDP)")
    common(serve)
    serve.add_argument("--speed", type=float, default=1.0, help="times real time (default 1)")
    serve.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    serve.add_argument("--no-gcs", action="store_true", help="no GCS link (ports 18570+i)")
    serve.add_argument("--instance", type=int, default=0,
                       help="PX4 instance of the first drone (system id instance + 1; ports: PX4's "
                            "for instances 0-9, then API 14900+j bound, 14600+j client)")
    serve.add_argument("--stats", metavar="FILE", help="write the link counters as JSON")
    serve.set_defaults(func=cmd_serve)

    fly = sub.add_parser("fly", help="fly PX4 vehicles in offboard with a coverage controller")
    common(fly)
    fly.add_argument("--vehicles", type=int, required=True,
                     help="N vehicles: system ids 1..N, listened for on 14540+i (i < 10; from "
                          "10 on, 14600+i)")
    fly.add_argument("--controller", default="decentralized-cvt",
                     help=f"{', '.join(CONTROLLER_NAMES)} or lpac:PATH")
    fly.add_argument("--steps", type=int, help="control steps (default run.steps)")
    fly.add_argument("--seed", type=int, help="the scenario seed: its world and starts "
                     "(default: the scenario's)")  # fmt: skip
    fly.add_argument("--out", help="output folder (default runs/fly-<scenario name>)")
    fly.add_argument("--ready-timeout", type=float, default=60.0,
                     help="wall seconds to wait for the vehicles at each stage")
    fly.set_defaults(func=cmd_fly)

def _no_default(default: object) -> bool:
    """None, a flag's False, an empty list or text, argparse's SUPPRESS (0 is a default)."""
    return default is None or default is False or default in ([], "", argparse.SUPPRESS)


class _HelpWithDefaults(argparse.HelpFormatter):
    """An option's help ends with its default, unless it has none or already names it."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        if (not action.option_strings or _no_default(default) or "default" in text
                or text == argparse.SUPPRESS):  # fmt: skip
            return action.help
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _HelpWithDefaults)
        super().__init__(*args, **kwargs)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="lpac-physics", description="LPAC multi-robot coverage control.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    backend_help = ("override run.backend: kinematic points (kinematic-gps: measured by [physics]"
                    "'s GPS) or MuJoCo quadrotors")
    compat_help = ("the CVTs as the paper's reference implementation (control.reference_compat; "
                   "kinematic backend): empty cells' goals, its position history")
    run = sub.add_parser("run", help="run controllers on a scenario (default: the paper's)")
    run.add_argument("scenario", nargs="?", help="scenario TOML; omitted = the paper's setting")
    run.add_argument(
        "--controller", action="append", metavar="NAME",
        help=f"controller to run (repeatable): {', '.join(CONTROLLER_NAMES)} or lpac:PATH",
    )  # fmt: skip
    run.add_argument("--seed", type=int, help="the scenario seed: its world and starts "
                     "(default: the scenario's)")  # fmt: skip
    run.add_argument("--steps", type=int, help="override run.steps")
    run.add_argument("--out", help="output folder (default runs/<scenario name>)")
    run.add_argument("--force", action="store_true",
                     help="replace the results of an earlier run in --out")
    run.add_argument("--idf", help="importance grid file (.npy/.npz) replacing the world")
    run.add_argument("--positions", help="initial positions file (x,y per line)")
    run.add_argument("--backend", choices=BACKENDS, help=backend_help)
    run.add_argument("--reference-compat", action="store_true", help=compat_help)
    run.add_argument("--quiet", action="store_true", help="no progress bar or table")
    run.add_argument("--viewer", choices=("meshcat",),
                     help="live 3-D view in a browser (Meshcat, on 127.0.0.1 only)")
    run.add_argument("--record", metavar="FILE.html",
                     help="write a self-contained replay page (one per controller if several)")
    run.set_defaults(func=cmd_run)

    controller_help = (
        f"controller (repeatable): {', '.join(CONTROLLER_NAMES)} or lpac:PATH to a policy file"
    )

    gen = sub.add_parser("generate", help="expert (Clairvoyant) data for imitation learning")
    gen.add_argument("scenario", nargs="?", help="scenario TOML; omitted = the paper's setting")
    gen.add_argument("--out", required=True, help="dataset folder (resumed if it exists)")
    gen.add_argument("--worlds", type=int, required=True, help="number of random worlds")
    gen.add_argument("--seed", dest="seed_base", type=int, default=0,
                     help="base seed of the family of worlds, as eval's (training data uses 0, "
                     "eval's test worlds 1000, its selection worlds 2000)")  # fmt: skip
    gen.add_argument("--every", type=int, default=5, help="store a sample every N steps")
    gen.add_argument(
        "--episode", choices=("until-converged", "fixed"),
        help="until-converged (default, the reference's): an episode ends once the expert has "
        "converged; fixed: run.steps steps, then copies of the converged state",
    )  # fmt: skip
    gen.add_argument("--converged-samples", type=int,
                     help="copies of the converged state at an episode's end (default 1)")
    gen.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes")
    _add_executor(gen)
    gen.add_argument(
        "--driver", default="clairvoyant", metavar="CONTROLLER",
        help="controller that moves the robots (lpac:PATH = DAgger-style data on the learner's "
        "states); Clairvoyant always labels",
    )  # fmt: skip
    gen.add_argument("--expert-mix", type=float, default=0.0,
                     help="with --driver: probability per step of executing the expert's action")
    gen.add_argument("--quiet", action="store_true", help="no progress bar or report")
    gen.set_defaults(func=cmd_generate, controller=None, seed=None, steps=None, idf=None,
                     positions=None)  # fmt: skip

    data = sub.add_parser("data", help="what an expert dataset holds; copy it cut to "
                          "until-converged or at another communication range")
    data.add_argument("data", metavar="DATA", help="dataset folder written by `generate`")
    data.add_argument("--until-converged", action="store_true",
                      help="write a copy whose episodes end at the expert's convergence, with no "
                      "state twice (needs --out)")  # fmt: skip
    data.add_argument("--comm-range-m", type=float, metavar="M",
                      help="write a copy of Clairvoyant-driven data as if generated with "
                      "comm.range_m = M (its graphs and neighbour maps; needs --out)")  # fmt: skip
    data.add_argument("--out", metavar="DST", help="new folder for the copy")
    data.add_argument("--json", action="store_true", help="print one JSON object")
    data.set_defaults(func=cmd_data)

    train = sub.add_parser("train", help="train an LPAC policy on expert data (resumable)")
    train.add_argument("data", nargs="+", help="dataset folder(s) written by `generate`")
    train.add_argument("--out", required=True, help="training folder (resumed if it exists)")
    train.add_argument("--epochs", type=int, help="passes over the data (default 10)")
    train.add_argument("--batch", type=int, help="samples (graphs) per step (default 64)")
    train.add_argument("--lr", type=float, help="peak learning rate (default the paper's 1e-4)")
    train.add_argument("--weight-decay", type=float, help="Adam's (default the paper's 1e-3)")
    train.add_argument("--warmup-steps", type=int,
                       help="optimiser steps of linear learning-rate warm-up (default 200)")
    train.add_argument("--no-cosine", action="store_true",
                       help="constant learning rate after the warm-up (default: cosine decay)")
    train.add_argument("--final-lr-fraction", type=float,
                       help="where the cosine decay ends, as a fraction of --lr (default 0)")
    train.add_argument("--ema-decay", type=float,
                       help="decay of the saved moving average of the weights (default 0.999; "
                       "0 = save the raw weights)")
    train.add_argument(
        "--mode", choices=("full", "frozen-conv", "frozen-cnn", "cached-features"),
        help="full (default); frozen-conv: keep the convolutions of --init or --init-cnn "
        "fixed and train the rest, their linear read-out included; frozen-cnn: keep that whole "
        "CNN fixed; cached-features: compute its features once and train the GNN and head on "
        "them",
    )  # fmt: skip
    train.add_argument("--cached-copies", type=int,
                       help="with cached-features: symmetries cached per sample, 1-8 (default 1)")
    train.add_argument("--features-cache", metavar="DIR",
                       help="with cached-features: folder of per-world CNN features, shared by "
                            "trainings with the same CNN (default OUT/features)")
    train.add_argument("--init-cnn", metavar="POLICY",
                       help="start the CNN (only) from this policy file's weights (with "
                       "--no-neighbour-maps, of its importance and boundary channels)")
    train.add_argument("--recompute-cnn-batchnorm", action="store_true",
                       help="re-estimate the CNN's BatchNorm statistics on these data's maps "
                       "before training: for a CNN kept fixed and fed maps unlike its "
                       "training's, e.g. at another --comm-range-m (implied by "
                       "--no-neighbour-maps with --init-cnn)")
    train.add_argument("--hops", type=int, default=3, help="K of the graph filters")
    train.add_argument("--head", choices=("reference", "relu"),
                       help="action head: reference (default; MLP with BatchNorm, as "
                       "CoverageControl) or relu (the first policy files')")
    train.add_argument("--position-offset", type=float,
                       help="added to p / W before the GNN (default 0.5, the reference's; 0 in "
                       "the first policy files)")
    train.add_argument("--no-neighbour-maps", action="store_true", help="ablation: 2 channels")
    train.add_argument("--no-positions", action="store_true", help="ablation: no positions")
    train.add_argument("--no-symmetries", action="store_true", help="no 8-fold augmentation")
    train.add_argument(
        "--precision", choices=("auto", "bf16", "fp32"), default="auto",
        help="bf16 = bfloat16 autocast; auto = bf16 on a GPU, and on a CPU only where it runs it "
        "natively (AMX or AVX512-BF16), where it is 2.5x faster; elsewhere it is emulated and "
        "~7x slower",
    )  # fmt: skip
    train.add_argument("--device", help="where to train: cpu (default), cuda, cuda:N")
    train.add_argument("--seed", type=int, default=0,
                       help="seed of the training: initial weights, validation split, sample "
                       "order and symmetries")  # fmt: skip
    train.add_argument("--init", metavar="POLICY", help="start from this policy file's weights")
    train.add_argument("--max-samples", type=int, default=0, help="cap samples per epoch")
    train.add_argument(
        "--save-epochs", action="store_true", help="also keep each epoch's policy (epoch-NNN.pt)"
    )
    train.add_argument("--threads", type=int, default=0, help="torch threads (0 = default)")
    train.add_argument("--quiet", action="store_true", help="no progress bar or report")
    train.set_defaults(func=cmd_train)

    pol = sub.add_parser(
        "policy", help="show a policy file; write a copy with a stop speed or its bias removed "
        "(and `policy import` / `policy export`: CoverageControl weights)"
    )  # fmt: skip
    pol.add_argument("policy", metavar="POLICY", help="policy file (.pt)")
    pol.add_argument(
        "--stop-speed", type=float, metavar="M/S",
        help="commands slower than this become 0 (0 = off); needs --out",
    )  # fmt: skip
    pol.add_argument(
        "--remove-bias", metavar="DATA",
        help="measure the network's constant, symmetry-breaking output on an expert dataset "
        "(use its training data) and subtract it (learning.equivariance); needs --out",
    )  # fmt: skip
    pol.add_argument("--bias-samples", type=int, default=96,
                     help="samples of DATA for --remove-bias (each runs in 8 symmetries)")
    pol.add_argument("--out", metavar="OUT.pt", help="where to write the changed copy")
    pol.add_argument("--why", default="", help="a note kept with the change in the file's info")
    pol.add_argument("--json", action="store_true", help="print one JSON object")
    pol.set_defaults(func=cmd_policy)

    imp = sub.add_parser(POLICY_ACTIONS["import"],
                         help="a policy file from the weights of another implementation")
    imp.add_argument("state_dict", metavar="STATE_DICT", help="its state_dict (.pt)")
    imp.add_argument("--from", dest="source", required=True, choices=("coveragecontrol",),
                     help="the implementation: CoverageControl (the paper's reference)")
    imp.add_argument("--out", required=True, metavar="FILE.pt", help="policy file to write")
    imp.add_argument("--window-cells", type=int,
                     help="side of the local map crop in cells the network was trained with "
                     "(CoverageControl's pLocalMapSize; default the paper's 256)")
    imp.add_argument("--why", default="", help="a note kept in the file's info")
    imp.add_argument("--quiet", action="store_true", help="print nothing")
    imp.set_defaults(func=cmd_policy_import)
    exp = sub.add_parser(POLICY_ACTIONS["export"],
                         help="a policy's weights as another implementation's state_dict")
    exp.add_argument("policy", metavar="POLICY", help="policy file (.pt)")
    exp.add_argument("--to", required=True, choices=("coveragecontrol",),
                     help="the implementation: CoverageControl (the paper's reference)")
    exp.add_argument("--out", required=True, metavar="STATE_DICT.pt", help="file to write")
    exp.add_argument("--quiet", action="store_true", help="print nothing")
    exp.set_defaults(func=cmd_policy_export)

    ev = sub.add_parser("eval", help="controllers on the same random worlds: statistics, plots")
    ev.add_argument("scenario", nargs="?", help="scenario TOML; omitted = the paper's setting")
    ev.add_argument("--controller", action="append", metavar="NAME", help=controller_help)
    ev.add_argument("--worlds", type=int, default=20, help="number of random worlds M")
    ev.add_argument("--steps", type=int, help="steps T (default: the scenario's run.steps)")
    ev.add_argument("--seed", dest="seed_base", type=int, default=1000,
                    help="base seed of the family of worlds, as generate's (training data "
                    "uses 0, the test worlds 1000, the selection worlds 2000)")  # fmt: skip
    ev.add_argument("--out", help="output folder (default runs/eval-<scenario name>)")
    ev.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes")
    _add_executor(ev)
    ev.add_argument("--backend", choices=BACKENDS, help=backend_help)
    ev.add_argument("--reference-compat", action="store_true", help=compat_help)
    ev.add_argument("--paired-against", metavar="NAME",
                    help="also give every other controller's final cost minus NAME's, world by "
                    "world: mean, standard error, one-sided 95 %% upper bound, wins")
    ev.add_argument("--quiet", action="store_true", help="no progress bar or table")
    ev.set_defaults(func=cmd_eval, seed=None, idf=None, positions=None)

    sw = sub.add_parser("sweep", help="an eval in every cell of a grid of scenario keys")
    sw.add_argument("sweep", metavar="SWEEP.toml",
                    help="sweep file: [sweep] controllers, worlds, steps, seed; [grid] keys")
    sw.add_argument("--out", help="output folder (default runs/sweep-<file name>; resumed)")
    sw.add_argument("--worlds", type=int,
                    help="worlds a cell instead of the file's (the first N of its worlds)")
    sw.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes")
    _add_executor(sw)
    sw.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    sw.set_defaults(func=cmd_sweep)

    res = sub.add_parser("results", help="the results page (Markdown) from finished sweeps")
    res.add_argument("folders", nargs="+", metavar="SWEEP_DIR", help="sweep output folders")
    res.add_argument("--out", default="docs/RESULTS.md", help="the page to write")
    res.add_argument("--intro", metavar="FILE.md", help="Markdown put above the sections")
    res.add_argument("--quiet", action="store_true", help="print nothing")
    res.set_defaults(func=cmd_results)

    pts = sub.add_parser("points", help="traffic-light-like feature locations of synthetic "
                         "street-grid cities, one points file each")  # fmt: skip
    pts.add_argument("--out", required=True, help="folder for city-NN.csv")
    pts.add_argument("--cities", type=int, default=20, help="how many cities")
    pts.add_argument("--seed", type=int, default=0, help="city i draws from (seed, i)")
    pts.add_argument("--size-m", type=float, default=1024.0, help="side of each city's square")
    pts.add_argument("--counts", type=int, nargs=2, default=[8, 100], metavar=("LOW", "HIGH"),
                     help="signals per city, log-uniform in [LOW, HIGH] (the paper's cities: "
                     "9-86)")  # fmt: skip
    pts.set_defaults(func=cmd_points)

    fig = sub.add_parser("figures", help="the paper's figures from an `eval` folder")
    fig.add_argument("eval_dir", metavar="EVAL_DIR", help="folder written by `eval` (eval.json)")
    fig.add_argument("--out", help="where to write them (default: EVAL_DIR)")
    fig.add_argument("--format", action="append", choices=FIGURE_FORMATS,
                     help="file format (repeatable; default png)")  # fmt: skip
    fig.set_defaults(func=cmd_figures)

    bench = sub.add_parser("bench", help="time the core operations at the paper's setting")
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.add_argument("--repeats", type=int, default=200, help="timed repeats per figure")
    bench.add_argument("--scaling", action="store_true", help="step time vs robots and world size")
    bench.add_argument(
        "--policy", nargs="?", const="", metavar="PATH",
        help="time LPAC (maps, network, step), data generation and training instead; "
        "PATH = a policy file (default: an untrained network, same timings)",
    )  # fmt: skip
    bench.set_defaults(func=cmd_bench)

    schema = sub.add_parser("schema", help="print the scenario schema as a Markdown table")
    schema.add_argument("--update", metavar="README",
                        help="rewrite the table between the file's schema markers instead")
    schema.set_defaults(func=cmd_schema)
    _add_mavlink_parsers(sub)
    return parser


def _add_executor(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--executor", choices=EXECUTORS, default="local",
                        help="where the worlds run: processes on this machine, or Ray tasks "
                        "(pip install -e '.[cluster]')")  # fmt: skip
    parser.add_argument("--ray-address", metavar="HOST:PORT",
                        help="with --executor ray: join this cluster (default: start one on "
                        "this machine with --workers CPUs)")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    # before PyTorch's first product: an LPAC run is then the same on any thread count
    request_thread_invariant_products()
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) >= 2 and argv[0] == "policy" and argv[1] in POLICY_ACTIONS:
        argv = [POLICY_ACTIONS[argv[1]], *argv[2:]]
    args = build_parser().parse_args(argv)
    try:
        with interrupts_outside_imports():
            return args.func(args)
    except BrokenPipeError:
        # the reader went away (`lpac-physics ... | head`): stop quietly, as Unix tools do;
        # stdout goes to /dev/null so that flushing it at exit does not raise again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except BaseException as err:
        # Ctrl-C, also where it surfaces as another error it caused: a SystemError out of a
        # Numba kernel (``interrupts``), an ImportError out of an extension module's start
        if is_interrupt(err):
            return interrupted_exit()
        if isinstance(err, (ConfigError, ValueError, OSError, MissingPackageError)):
            print(f"lpac-physics: error: {err}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
