"""``delaycomp reproduce``: both case studies of the paper end to end, every stage cached.

Stages (each a folder under ``OUT/cache`` keyed by a hash of its inputs, :mod:`delaycomp.cache`):

1. ``logs``: the simulator runs the data set and the open-loop study need (Parquet logs):
   ideal runs for the paper protocol, also runs under delay when the profile's
   ``dataset_spec`` names them (a predicted run with a learned predictor is refused: its models
   are what the reproduction trains).
2. ``dataset``: the learned predictors' data set (docs/design.md, "Data protocol") from those
   logs, by the profile's ``dataset_spec`` (default: the paper protocol).
3. ``tune`` (only with ``tune = true`` or ``--tune``): Bayesian optimisation of the PiLSTM's
   Table I row of each coupling variable, ``tune_trials`` finished trials each
   (:mod:`delaycomp.predict.tuning`; the studies live in ``OUT/cache/tune-<key>.db``, outside
   the stage folder, so an interrupted tuning resumes). Its ``tuned.toml`` is then the training
   profile of every model, and a ``pilstm_table1`` model trained with the profile's own rows
   gives the Delta_n of those rows beside the tuned ones.
4. ``train-<model>``: one network per coupling variable for each model of the profile
   (PiLSTM, its lambda = 0 ablation, GRU, LSTM+GRU); the networks of every training stage not
   cached train together in one pool of ``jobs`` processes, one torch thread each (the same
   weights as one after the other: each network's training is seeded and single-threaded).
5. ``table2``: one-step RMSE of every model on train and the three test sets (Table II).
6. ``open-loop``: Delta_n and RMSE per operator x variable x predictor at 1.25 s (Table III:
   ``conv-paper``, eq 11 with the paper's gains, is the paper's Conv column; ``conv``, the gains
   tuned here, is a column of its own), with the time-series figures (Figs 4-7).
7. ``closed-loop``: ideal and delayed runs of every operator at 1.0 + U(-0.25, 0.25) s over
   several seeds, and the profile's ``closed_loop_cases`` (default: ``conv``, ``conv-paper``,
   the trained models of ``closed_loop_models``, the oracle; Table IV, Figs 8-14).
8. ``track-maps``: the first operator's ideal run on every track, drawn over the phi field.

Each stage's wall and CPU time (this process's and its ended workers', s) are kept in its
``stage.json`` and shown in the report's "Run" table with the run's totals.

Each stage returns a typed artefact (:mod:`delaycomp.evaluate.artefacts`) that saves itself into
its cache folder; :mod:`delaycomp.evaluate.report` writes ``report.md`` and ``report.html`` from
those artefacts. The inputs of a stage include the contents of the configuration files it
reads, so an edited operator profile reruns the simulations and everything after them, and an
edited training profile reruns training and what follows, but not the simulations.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import Field, field_validator

from delaycomp.cache import UNREADABLE, StageCache, StageResult, stage_key
from delaycomp.config import (
    ConfigError,
    StrictModel,
    config_dir,
    load_toml,
    resolve_config,
    validate,
)
from delaycomp.evaluate.artefacts import (
    ClosedLoopResult,
    FigureFile,
    HeldOutResult,
    OpenLoopResult,
    RunLogs,
    Table2,
    TrackMaps,
    TrainedModels,
    TunedProfile,
)
from delaycomp.evaluate.grid import map_processes, shared_pool
from delaycomp.files import FolderLock
from delaycomp.signals import COUPLING_VARIABLES

__all__ = ["ModelSpec", "ReproduceProfile", "load_reproduce_profile", "Pipeline", "reproduce"]


class ModelSpec(StrictModel):
    """One learned-predictor family: a network per coupling variable."""

    name: str = Field(pattern=r"^[a-z0-9_]+$")
    cell: str = Field(pattern=r"^(lstm|gru|lstm_gru)$")
    lam: float | None = Field(default=None, alias="lambda", ge=0.0, le=1e6)


class ReproduceProfile(StrictModel):
    """``configs/experiments/<name>.toml``."""

    name: str
    description: str
    training_profile: str
    training_config: str | None = None  # profiles file (default: the packaged pilstm.toml)
    dataset_spec: str | None = None  # configs/datasets/ name or file (default: paper protocol)
    model: list[ModelSpec] = Field(min_length=1)
    operators: list[str] = ["1", "2", "3", "4", "5"]
    dataset_delay: str = "1.25"
    open_loop_delay: str = "1.25"
    open_loop_track: str = "C"
    # Predictors of Table III besides the trained models (registered names).
    open_loop_predictors: list[str] = Field(default=["conv", "conv-paper", "extrapolate"],
                                            min_length=1)
    closed_loop_delay: str = "1.0+-0.25"
    closed_loop_track: str = "C"
    closed_loop_seeds: list[int] = Field(min_length=1)
    closed_loop_models: list[str] = ["pilstm"]
    # Cases of Table IV and the held-out protocol besides ideal and delayed (always run) and
    # the trained models of closed_loop_models: table labels (closed_loop.parse_case).
    closed_loop_cases: list[str] = ["predicted-conv", "predicted-conv-paper", "oracle"]
    # Cases also run with the station's predictive display (issue 25): "<label>+display-<name>"
    # with <label> "delayed" (the display alone) or a compared case's label, e.g.
    # "predicted-robust-pilstm+display-predicted"; <name> "predicted", "oracle" or a plugin's.
    display_cases: list[str] = []
    generalisation: str = "generalisation"  # held-out protocol (configs/protocols/)
    seed: int = 0
    tune: bool = False  # Bayesian optimisation of the PiLSTM's rows before training
    tune_trials: int = Field(default=12, ge=1)  # finished trials per coupling variable
    tune_sampler: str = Field(default="gp", pattern=r"^(gp|tpe)$")


    @field_validator("closed_loop_cases")
    @classmethod
    def _known_cases(cls, labels: list[str]) -> list[str]:
        from delaycomp.evaluate.closed_loop import parse_case

        for label in labels:
            if label in ("ideal", "delayed"):
                raise ValueError(f"case {label!r} is always run; list only the others")
            parse_case(label)
        if len(set(labels)) != len(labels):
            raise ValueError(f"a case is listed twice in {labels}")
        return labels

    @field_validator("display_cases")
    @classmethod
    def _display_labels(cls, labels: list[str]) -> list[str]:
        from delaycomp.sim.display import available_displays

        displays = [d for d in available_displays() if d != "none"]  # plugins' included

        for label in labels:
            base, sep, display = label.partition("+display-")
            if not sep or display not in displays or not base:
                raise ValueError(f"display case {label!r}: expected '<case label>+display-"
                                 f"<{'|'.join(displays)}>'")
        if len(set(labels)) != len(labels):
            raise ValueError(f"a display case is listed twice in {labels}")
        return labels


def load_reproduce_profile(name_or_path: str | Path) -> ReproduceProfile:
    return load_toml(resolve_config("experiments", name_or_path), ReproduceProfile)


#: Tracks shown with the first operator's ideal path in the report.
TRACK_MAPS = ("A", "B", "C")


def _files_sha256(*patterns: str) -> str:
    """Hash of the packaged config files matching ``patterns`` (their names and contents)."""
    h = hashlib.sha256()
    root = config_dir()
    for pattern in patterns:
        for path in sorted(root.glob(pattern)):
            h.update(path.relative_to(root).as_posix().encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


#: Config files the simulation reads (any change reruns the runs and everything after).
SIMULATOR_CONFIGS = ("rover.toml", "haptic.toml", "control.toml", "operators/*.toml",
                     "tracks/*.toml", "soils/*.toml", "wheels/*.toml", "predictors.toml",
                     "wave.toml")


def _train_one(dataset_dir: str, variable: str, profile_name: str, config: str | None,
               cell: str, lam: float | None, out_dir: str) -> dict[str, Any]:
    """Worker: train and save one network (one thread per process).

    Every model trains with the profile's rows (tuned rows are tuned for the PiLSTM); where a
    row has fewer layers than the cell needs (a tuned depth 1 for the LSTM+GRU hybrid), the
    depth is raised to the cell's minimum and the returned facts say so (``depth_raised``).
    """
    from delaycomp.data.datasets import read_dataset
    from delaycomp.predict.networks import MIN_DEPTH
    from delaycomp.predict.training import load_profile, save_checkpoint, train, write_history

    profile = load_profile(profile_name, config)
    update: dict[str, Any] = {"threads": 1}
    if lam is not None:
        update["lam"] = lam
    profile = profile.model_copy(update=update)
    row = profile.hyperparameters(variable)
    raised = row.depth < MIN_DEPTH[cell]
    if raised:
        row = row.model_copy(update={"depth": MIN_DEPTH[cell]})
    start, start_cpu = time.perf_counter(), time.process_time()
    result = train(read_dataset(dataset_dir), variable, profile, cell=cell, hyperparameters=row,
                   progress=False)
    save_checkpoint(Path(out_dir) / variable, result.model, result.meta)
    write_history(Path(out_dir) / f"{variable}_history", result.history)
    return {"variable": variable, "wall_s": time.perf_counter() - start,
            "cpu_s": time.process_time() - start_cpu,
            "best_epoch": result.meta.best_epoch, "epochs_run": result.meta.epochs_run,
            "best_val_loss": result.meta.best_val_loss, "depth": row.depth,
            "depth_raised": raised}


def _move_files(staging: Path, folder: Path) -> None:
    """Move the files of the staging folder ``staging`` into ``folder``; remove ``staging``."""
    for path in sorted(staging.iterdir()):
        path.rename(folder / path.name)
    staging.rmdir()


def _tune_one(dataset_dir: str, variable: str, profile_name: str, config: str | None,
              storage: str, trials: int, sampler: str, seed: int) -> dict[str, Any]:
    """Worker: tune the PiLSTM of one variable (one thread per process)."""
    from delaycomp.data.datasets import read_dataset
    from delaycomp.predict.training import load_pilstm_config, load_profile
    from delaycomp.predict.tuning import tune

    profile = load_profile(profile_name, config).model_copy(update={"threads": 1})
    space = load_pilstm_config(config).tuning or load_pilstm_config().tuning
    start = time.perf_counter()
    result = tune(read_dataset(dataset_dir), variable, profile, space, n_trials=trials,
                  storage=storage, cell="lstm", sampler=sampler, seed=seed, progress=False)
    return {"variable": variable, "wall_s": time.perf_counter() - start,
            "best": result.best.model_dump(), "best_val_loss": result.best_val_loss,
            "trials": result.trials, "study": result.study_name, "storage": result.storage}


def train_stage(model: str) -> str:
    """Name of the stage that trains ``model``'s networks."""
    return f"train-{model}"


@dataclass
class Pipeline:
    """The stages of one reproduction; ``results`` (cache facts) and ``artefacts`` (typed
    stage outputs, :mod:`delaycomp.evaluate.artefacts`) fill as they run."""

    profile: ReproduceProfile
    out_dir: Path
    jobs: int = field(default_factory=lambda: max(1, os.cpu_count() or 1))
    scheduler: str | None = None  # Dask scheduler of the episode grids (None: local processes)
    log: Callable[[str], None] = print
    #: False: no learned model anywhere (no training; the benchmark's quick suite and plugins).
    train_models: bool = True
    results: dict[str, StageResult] = field(default_factory=dict)
    artefacts: dict[str, Any] = field(default_factory=dict)

    #: The model trained with the profile's own rows when the pipeline tunes (Delta_n beside).
    TABLE1_MODEL = ModelSpec(name="pilstm_table1", cell="lstm")

    def __post_init__(self) -> None:
        self.cache = StageCache(self.out_dir / "cache")
        #: Training profile (name, file) of every model: the profile's, or the tuned one.
        self.training = (self.profile.training_profile, self.profile.training_config)

    @property
    def models(self) -> list[ModelSpec]:
        """The profile's models, and ``pilstm_table1`` when the PiLSTM rows were tuned (none
        without :attr:`train_models`)."""
        if not self.train_models:
            return []
        return [*self.profile.model, *([self.TABLE1_MODEL] if self.profile.tune else [])]

    # -- helpers -----------------------------------------------------------------------------
    def _run(self, name: str, inputs: dict[str, Any], build: Callable[[Path], Any],
             artefact: type, spent: tuple[float, float] = (0.0, 0.0)) -> Any:
        """Run (or reuse) a stage whose ``build(folder)`` returns the artefact to save
        (``spent``: wall and CPU time of its work done before, :meth:`StageCache.run`)."""
        self.log(f"[{name}] ...")

        def build_and_save(folder: Path) -> None:
            build(folder).save(folder)

        res = self.cache.run(name, inputs, build_and_save, spent)
        try:
            loaded = artefact.load(res.path)
        except UNREADABLE as err:  # a damaged cache entry; a fresh one that fails is a bug
            if not res.cached:
                raise
            self.cache.discard(res.path, err)
            res = self.cache.run(name, inputs, build_and_save)
            loaded = artefact.load(res.path)
        how = "cached" if res.cached else f"done in {res.wall_s:.1f} s"
        self.log(f"[{name}] {how} -> {res.path.name}")
        self.results[name] = res
        self.artefacts[name] = loaded
        return loaded

    def _key(self, name: str) -> str:
        return self.results[name].key

    def _models_key(self, models) -> dict[str, str]:
        return {m.name: self._key(train_stage(m.name)) for m in models}

    def _dataset_spec(self):
        from delaycomp.data.datasets import load_dataset_spec
        from delaycomp.predict.robust import MODEL_PREDICTORS

        spec = load_dataset_spec(self.profile.dataset_spec)
        learned = sorted({s.predictor for _, s in spec.sources()
                          if s.case == "predicted" and s.predictor in MODEL_PREDICTORS})
        if learned:
            raise ConfigError(f"dataset_spec {self.profile.dataset_spec}: predicted runs with "
                              f"{', '.join(learned)} need trained models, which the "
                              "reproduction trains on these data; build such a data set with "
                              "`delaycomp dataset --spec ... --models DIR` instead")
        return spec

    def _runs(self) -> dict[tuple, Any]:
        """The episode config of every simulated run the data set and the open-loop study
        need, by run key (:attr:`~delaycomp.data.datasets.SourceSpec.run_key`)."""
        from delaycomp.sim.episode import EpisodeConfig

        runs = {s.run_key: s.episode_config() for _, s in self._dataset_spec().sources()}
        for op in self.profile.operators:  # the open-loop study's ideal runs
            key = (op, self.profile.open_loop_track, self.profile.seed)
            runs.setdefault(key, EpisodeConfig.make(track=key[1], operator=op, case="ideal",
                                                    seed=key[2]))
        return dict(sorted(runs.items(), key=lambda kv: tuple(map(str, kv[0]))))

    def _learned_cases(self, learned: list[ModelSpec]) -> list:
        """Predicted cases of the trained ``learned`` models; the PiLSTM also as
        ``robust-pilstm`` (the same network combined with the delayed value by its own scores)."""
        from delaycomp.evaluate.closed_loop import Case

        cases = []
        for m in learned:
            models = {"models": str(self.model_dir(m.name))}
            cases.append(Case("predicted", _predictor_name(m.cell), models, f"predicted-{m.name}"))
            if m.name == "pilstm":
                cases.append(Case("predicted", "robust-pilstm", models))
        return cases

    @property
    def closed_loop_learned(self) -> list[ModelSpec]:
        """The trained models Table IV and the held-out protocol run (``closed_loop_models``)."""
        return [m for m in self.profile.model if m.name in self.profile.closed_loop_models
                and self.train_models]

    def compared_cases(self) -> list:
        """The cases Table IV and the held-out protocol judge against ideal and delayed: the
        profile's predicted ``closed_loop_cases``, the trained ``closed_loop_models`` (after
        :meth:`train`), then the profile's other cases (the oracle, ...)."""
        from delaycomp.evaluate.closed_loop import parse_case

        listed = [parse_case(label) for label in self.profile.closed_loop_cases]
        cases = ([c for c in listed if c.case == "predicted"]
                 + self._learned_cases(self.closed_loop_learned)
                 + [c for c in listed if c.case != "predicted"])
        return cases + self._display_cases(cases)

    def _display_cases(self, compared: list) -> list:
        """The ``display_cases`` of the profile: each a compared case (or ``delayed``, the
        display alone) with the station's predictive display on."""
        from delaycomp.evaluate.closed_loop import Case

        by_label = {c.label: c for c in [Case("delayed"), *compared]}
        out = []
        for label in self.profile.display_cases:
            base, _, display = label.partition("+display-")
            if base not in by_label:
                raise ConfigError(f"profile {self.profile.name!r}: display case {label!r}: "
                                  f"{base!r} is not a compared case; expected one of "
                                  f"{', '.join(by_label)}")
            c = by_label[base]
            out.append(Case(c.case, c.predictor, dict(c.options), display=display))
        return out

    def model_dir(self, model: str) -> Path:
        """Folder of ``model``'s checkpoints (after :meth:`train`)."""
        return self.artefacts[train_stage(model)].folder

    # -- stages ------------------------------------------------------------------------------
    def logs(self) -> RunLogs:
        from delaycomp.evaluate.grid import run_grid

        runs = self._runs()

        def build(folder: Path) -> RunLogs:
            results = run_grid(list(runs.values()), jobs=self.jobs, keep_logs=True, desc="runs",
                               scheduler=self.scheduler)
            return RunLogs({k: r.log for k, (_, r) in zip(runs, results, strict=True)},
                           {k: s for k, (s, _) in zip(runs, results, strict=True)})

        return self._run("logs", {"runs": list(runs),
                                  "configs": _files_sha256(*SIMULATOR_CONFIGS)},
                         build, RunLogs)

    def track_maps(self) -> TrackMaps:
        """The tracks with the first operator's ideal path coloured by slip (one figure)."""
        from delaycomp.evaluate.episode_plots import plot_track_maps
        from delaycomp.evaluate.grid import run_grid
        from delaycomp.sim.episode import EpisodeConfig

        op, seed = self.profile.operators[0], self.profile.seed

        def build(folder: Path) -> TrackMaps:
            configs = [EpisodeConfig.make(track=t, operator=op, case="ideal", seed=seed)
                       for t in TRACK_MAPS]
            results = run_grid(configs, jobs=self.jobs, keep_logs=True, desc="track maps",
                               scheduler=self.scheduler)
            path = plot_track_maps([r.track for _, r in results], [r.log for _, r in results],
                                   folder / "tracks.png")
            return TrackMaps(FigureFile(path, {"operator": op, "tracks": list(TRACK_MAPS)}))

        return self._run("track-maps", {"tracks": TRACK_MAPS, "operator": op, "seed": seed,
                                        "configs": _files_sha256(*SIMULATOR_CONFIGS)},
                         build, TrackMaps)

    def dataset(self):
        from delaycomp.data.datasets import CouplingDataset, build_dataset

        spec = self._dataset_spec()

        def build(folder: Path) -> CouplingDataset:
            return build_dataset(spec, self.artefacts["logs"].logs, self.profile.dataset_delay,
                                 self.profile.seed)

        return self._run("dataset", {"logs": self._key("logs"), "spec": spec.model_dump(),
                                     "delay": self.profile.dataset_delay,
                                     "seed": self.profile.seed}, build, CouplingDataset)

    def tune(self) -> TunedProfile:
        """Tune the PiLSTM's row of each variable; the artefact holds ``tuned.toml``."""
        from delaycomp.evaluate.tables import write_csv
        from delaycomp.predict.training import (
            VariableHyperparameters,
            load_pilstm_config,
            load_profile,
        )
        from delaycomp.predict.tuning import TuningResult, study_note, write_tuned_config

        name, config = self.profile.training_profile, self.profile.training_config
        profile = load_profile(name, config)
        space = load_pilstm_config(config).tuning or load_pilstm_config().tuning
        inputs = {"dataset": self._key("dataset"),
                  "training": profile.model_dump(mode="json", by_alias=True),
                  "space": space.model_dump(mode="json"), "trials": self.profile.tune_trials,
                  "sampler": self.profile.tune_sampler, "seed": self.profile.seed}
        storage = str(self.cache.root / f"tune-{stage_key('tune', inputs)}.db")

        def build(folder: Path) -> TunedProfile:
            args = [(str(self.results["dataset"].path), v, name, config, storage,
                     self.profile.tune_trials, self.profile.tune_sampler, self.profile.seed)
                    for v in COUPLING_VARIABLES]
            infos = self._map(_tune_one, args)
            for info in infos:
                result = TuningResult(VariableHyperparameters(**info["best"]),
                                      info["best_val_loss"],
                                      info["trials"], info["study"], info["storage"])
                write_tuned_config(folder / TunedProfile.FILE, profile, info["variable"],
                                   result.best, space, note=study_note(
                                       result, self.profile.tune_sampler, self.profile.seed))
                write_csv(info.pop("trials"), folder / f"trials_{info['variable']}.csv")
                self.log(f"    {info['variable']}: best validation RMSE "
                         f"{info['best_val_loss']:.4f} after {info['wall_s']:.0f} s")
            return TunedProfile(folder, infos)

        tuned = self._run("tune", inputs, build, TunedProfile)
        self.training = ("tuned", str(tuned.profile_file))
        return tuned

    def _map(self, fn, args: list[tuple]) -> list:
        """``fn(*a)`` for each ``a``: here with one job, else over worker processes."""
        if self.jobs == 1:
            return [fn(*a) for a in args]
        return map_processes(fn, args, self.jobs)

    def _training_inputs(self, model: ModelSpec) -> tuple[str, str | None, dict[str, Any]]:
        """Training profile (name, file) of ``model`` and the inputs of its stage."""
        from delaycomp.predict.training import load_profile

        name, config = (self.training if model is not self.TABLE1_MODEL else
                        (self.profile.training_profile, self.profile.training_config))
        return name, config, {"dataset": self._key("dataset"),
                              "training": load_profile(name, config).model_dump(
                                  mode="json", by_alias=True),
                              "cell": model.cell, "lambda": model.lam}

    def train(self) -> dict[str, TrainedModels]:
        """Train every model's networks: those of every stage not cached go to one pool of
        :attr:`jobs` processes together (one torch thread each, :func:`_train_one`), then
        each stage takes its networks' files; the pool's wall and CPU time are shared out
        over the stages by their networks' CPU time."""
        plans = {m.name: (m, *self._training_inputs(m)) for m in self.models}
        dataset_dir = str(self.results["dataset"].path)

        def args(model: ModelSpec, name: str, config: str | None, folder: Path) -> list[tuple]:
            return [(dataset_dir, v, name, config, model.cell, model.lam, str(folder))
                    for v in COUPLING_VARIABLES]

        pending = {n: self.cache.root / f".{train_stage(n)}-{stage_key(train_stage(n), p[3])}"
                                        ".trained"
                   for n, p in plans.items() if not self._on_disk(train_stage(n), p[3])}
        trained, spent = self._train_together(
            {n: args(*plans[n][:3], folder) for n, folder in pending.items()})
        out = {}
        for n, (model, name, config, inputs) in plans.items():

            def build(folder: Path, n=n, model=model, name=name, config=config):
                if n in trained:  # trained in the shared pool: take its files
                    _move_files(pending.pop(n), folder)
                    infos = trained.pop(n)
                else:  # a damaged cached stage found only now: trained here
                    infos = self._map(_train_one, args(model, name, config, folder))
                for info in infos:
                    raised = (f", depth raised to {info['depth']} ({model.cell} needs it)"
                              if info["depth_raised"] else "")
                    self.log(f"    {model.name} {info['variable']}: {info['wall_s']:.1f} s, "
                             f"best epoch {info['best_epoch']}/{info['epochs_run']}{raised}")
                return TrainedModels(folder, infos)

            out[n] = self._run(train_stage(n), inputs, build, TrainedModels,
                               spent.get(n, (0.0, 0.0)))
        return out

    def _on_disk(self, name: str, inputs: dict[str, Any]) -> bool:
        return (self.cache.root / f"{name}-{stage_key(name, inputs)}").exists()

    def _train_together(self, args: dict[str, list[tuple]]
                        ) -> tuple[dict[str, list[dict]], dict[str, tuple[float, float]]]:
        """Every network of ``args`` (stage -> :func:`_train_one` arguments, each writing
        into its stage's staging folder) over one pool; the infos by stage and each stage's
        share of the pool's wall and CPU time (in proportion to its networks' CPU time)."""
        from delaycomp.workers import cpu_time_s

        if not args:
            return {}, {}
        for folder in {Path(a[-1]) for calls in args.values() for a in calls}:
            shutil.rmtree(folder, ignore_errors=True)  # an interrupted run's
            folder.mkdir(parents=True)
        flat = [(n, a) for n, calls in args.items() for a in calls]
        start, start_cpu = time.perf_counter(), cpu_time_s()
        infos = self._map(_train_one, [a for _, a in flat])
        wall, cpu = time.perf_counter() - start, cpu_time_s() - start_cpu
        by_stage: dict[str, list[dict]] = {n: [] for n in args}
        for (n, _), info in zip(flat, infos, strict=True):
            by_stage[n].append(info)
        own = {n: sum(i["cpu_s"] for i in got) for n, got in by_stage.items()}
        total = sum(own.values()) or 1.0
        return by_stage, {n: (wall * c / total, cpu * c / total) for n, c in own.items()}

    def table2(self) -> Table2:
        from delaycomp.evaluate.offline import one_step_rmse

        def build(folder: Path) -> Table2:
            ds = self.artefacts["dataset"]
            return Table2([{"variable": v, "model": m.name,
                            **one_step_rmse(self.model_dir(m.name) / v, ds, v)}
                           for m in self.models for v in COUPLING_VARIABLES])

        return self._run("table2", {"dataset": self._key("dataset"),
                                    "models": self._models_key(self.models)},
                         build, Table2)

    def open_loop_spec(self):
        """The open-loop study of the profile (``open_loop_predictors``, then every trained
        model by its name; after :meth:`train`)."""
        from delaycomp.evaluate.studies import OpenLoopSpec, ReplayedPredictor
        from delaycomp.predict.base import PredictorSpec
        from delaycomp.sim.channel import parse_delay

        named = [ReplayedPredictor(label=n, predictor=PredictorSpec(n))
                 for n in self.profile.open_loop_predictors]
        learned = [ReplayedPredictor(label=m.name, predictor=PredictorSpec(
            _predictor_name(m.cell), {"models": str(self.model_dir(m.name))}))
            for m in self.models]
        return OpenLoopSpec(operators=[int(op) for op in self.profile.operators],
                            track=self.profile.open_loop_track,
                            delay=parse_delay(self.profile.open_loop_delay),
                            seed=self.profile.seed, predictors=named + learned)

    def open_loop(self) -> OpenLoopResult:
        """:func:`~delaycomp.evaluate.studies.run_open_loop` of :meth:`open_loop_spec` on the
        ideal runs of the ``logs`` stage (the stage key: the spec's and the logs')."""
        from delaycomp.evaluate.studies import run_open_loop

        spec = self.open_loop_spec()

        def build(folder: Path) -> OpenLoopResult:
            logs = self.artefacts["logs"].logs
            return run_open_loop(spec, logs={op: logs[(str(op), spec.track, spec.seed)]
                                             for op in spec.operators},
                                 jobs=self.jobs, out_dir=folder)

        return self._run("open-loop", {"logs": self._key("logs"), "spec": spec.key()},
                         build, OpenLoopResult)

    def closed_loop(self) -> ClosedLoopResult:
        """:func:`~delaycomp.evaluate.studies.run_closed_loop` of the profile's Table IV study
        (ideal, delayed and :meth:`compared_cases`; the stage key: the spec's and the
        simulator's config files)."""
        from delaycomp.evaluate.closed_loop import Case
        from delaycomp.evaluate.studies import CaseSpec, ClosedLoopSpec, run_closed_loop
        from delaycomp.sim.channel import parse_delay

        cases = [Case("ideal"), Case("delayed"), *self.compared_cases()]
        spec = ClosedLoopSpec(
            operators=self.profile.operators, track=self.profile.closed_loop_track,
            delay=parse_delay(self.profile.closed_loop_delay),
            cases=[CaseSpec.of(c) for c in cases], seeds=self.profile.closed_loop_seeds)

        def build(folder: Path) -> ClosedLoopResult:
            return run_closed_loop(spec, jobs=self.jobs, scheduler=self.scheduler,
                                   out_dir=folder)

        return self._run("closed-loop", {"configs": _files_sha256(*SIMULATOR_CONFIGS),
                                         "spec": spec.key()}, build, ClosedLoopResult)

    def generalisation(self) -> HeldOutResult:
        """The held-out protocol (:mod:`delaycomp.evaluate.generalisation`) for the cases of
        :meth:`compared_cases` (the stage key: the spec's and the simulator's config files)."""
        from delaycomp.evaluate.generalisation import load_generalisation_spec
        from delaycomp.evaluate.studies import CaseSpec, HeldOutSpec, run_held_out

        spec = HeldOutSpec(protocol=load_generalisation_spec(self.profile.generalisation),
                           cases=[CaseSpec.of(c) for c in self.compared_cases()])

        def build(folder: Path) -> HeldOutResult:
            return run_held_out(spec, folder, jobs=self.jobs, scheduler=self.scheduler)

        return self._run("generalisation", {"configs": _files_sha256(*SIMULATOR_CONFIGS),
                                            "spec": spec.key()}, build, HeldOutResult)


def _predictor_name(cell: str) -> str:
    """Registered learned predictor whose checkpoints have recurrent layers ``cell``."""
    from delaycomp.predict.learned import PREDICTOR_CELLS

    return next(n for n, c in PREDICTOR_CELLS.items() if c == cell)


def reproduce(profile_name: str, out_dir: str | Path, *, jobs: int | None = None,
              log: Callable[[str], None] = print, tune: bool | None = None,
              tune_trials: int | None = None, scheduler: str | None = None) -> Path:
    """Run every stage (reusing cached ones) and write the report; return its path.

    ``tune`` and ``tune_trials`` override the profile's keys; ``scheduler`` runs the episode
    grids on a Dask cluster. The output folder is locked while it runs
    (:class:`~delaycomp.files.FolderLock`): a second reproduction there is refused.
    """
    profile = load_reproduce_profile(profile_name)
    changes = {k: v for k, v in (("tune", tune), ("tune_trials", tune_trials)) if v is not None}
    if changes:
        profile = validate(ReproduceProfile, profile.model_dump(by_alias=True) | changes,
                           "command line (--tune, --tune-trials)")
    jobs = jobs or max(1, os.cpu_count() or 1)
    with FolderLock(out_dir, "reproduction"):
        return _reproduce(Pipeline(profile, Path(out_dir), jobs=jobs, log=log,
                                   scheduler=scheduler))


def _reproduce(pipe: Pipeline) -> Path:
    """Every stage of ``pipe``, then the report."""
    from delaycomp.evaluate.report import write_report
    from delaycomp.workers import cpu_time_s

    profile, log = pipe.profile, pipe.log
    start, start_cpu = time.perf_counter(), cpu_time_s()
    # one pool of workers for every stage: each start costs seconds of imports and kernel loads
    with shared_pool(pipe.jobs) if pipe.jobs > 1 else contextlib.nullcontext():
        pipe.logs()
        pipe.dataset()
        if profile.tune:
            pipe.tune()
        pipe.train()
        pipe.table2()
        pipe.open_loop()
        pipe.closed_loop()
        pipe.generalisation()
        pipe.track_maps()
    art = pipe.artefacts
    path = write_report(profile, pipe.out_dir, list(pipe.results.values()),
                        table2=art["table2"], open_loop=art["open-loop"],
                        closed_loop=art["closed-loop"], held_out=art["generalisation"],
                        track_maps=art["track-maps"],
                        wall_s=time.perf_counter() - start, cpu_s=cpu_time_s() - start_cpu,
                        tuned=art.get("tune"),
                        table1_model=pipe.TABLE1_MODEL.name)
    log(f"report: {path} (and {path.with_suffix('.html').name})")
    return path
