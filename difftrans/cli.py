"""The ``difftrans`` command line: argument parsing and checking only; every command calls the
public API.

Every argument, the output folder and the cache folder are checked before any rendering or
fitting, so a mistake costs seconds, not the job. Output folders follow
:class:`difftrans.imageio.OutputFolder`: files land only inside ``--out``; a folder holding files
difftrans did not write is refused unless ``--overwrite``; a rerun removes only the files its
previous run recorded.

Exit codes, by cause (:mod:`difftrans.errors`):

- 0 done;
- 2 bad input (an :class:`~difftrans.errors.InputError`, a usage error, an OSError about a path
  the user gave), one line ``error: <field>: <what is wrong and the fix>``;
- 3 a fit that diverged (its outputs hold the best iterate);
- 4 an environment problem (an :class:`~difftrans.errors.EnvironmentProblem`: a scheduler nothing
  answers at, a full disk, no GL driver, an unusable DIFFTRANS_CACHE or DIFFTRANS_VARIANT, memory),
  one line ``error: <what>: <detail>``;
- 1 anything else, a plain ValueError or KeyError included: a bug, one line with the path of a
  log file holding the traceback (under ``$DIFFTRANS_CACHE/logs``, or the temporary folder);
- 130 interrupted.
"""

from __future__ import annotations

import errno
import math
import os
import sys
from typing import Annotated

import typer

from . import defaults
from .errors import EnvironmentProblem, FieldError, InputError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Fit real-time subsurface-scattering tricks to Mitsuba 3 ground truth.")

ResOpt = Annotated[tuple[int, int] | None, typer.Option("--res", help="image size W H (pixels)")]
OutOpt = Annotated[str, typer.Option("--out", help="output folder")]
OverwriteOpt = Annotated[bool, typer.Option(
    "--overwrite", help="write into a folder that holds files difftrans did not write (files of "
                        "the same names are replaced; nothing is deleted)")]

# ---- bounds of the numeric arguments (the scene's own sizes are bounded by the scene checks) ----
#: samples per pixel of any render
MAX_SPP = 1 << 20
#: Mitsuba's sampler seeds are 32-bit
MAX_SEED = 2**32 - 1
MAX_STEPS = 1_000_000
MAX_RESTARTS = 100
MAX_SUPERSAMPLE = 8
#: light-space map texels per side (the light-map builder's range, from 16)
SHADOW_RES = (16, 8192)
#: UV map texels per side (the UV rasteriser's range, from 16)
UV_RES = (16, 4096)


def _check_int(flag: str, value: int, lo: int, hi: int, what: str = "") -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise FieldError(flag, f"{value!r} is out of range; use a whole number from {lo} to "
                         f"{hi}{what}.")
    return value


def _spp_or_auto(spp: str, auto_spp: int) -> tuple[bool, int]:
    """``--spp N|auto`` -> (auto?, N, or ``auto_spp`` for auto); the range is checked by the caller."""
    if spp == "auto":
        return True, auto_spp
    try:
        return False, int(spp)
    except ValueError:
        raise FieldError("--spp", f"expected a whole number of samples per pixel or 'auto', got {spp!r}.") from None


def _check_models(model: list[str] | None) -> None:
    """``--model`` names (repeatable) must be registered models."""
    from .render.registry import MODEL_NAMES

    unknown = sorted(set(model or ()) - set(MODEL_NAMES))
    if unknown:
        raise FieldError("--model", f"unknown {', '.join(map(repr, unknown))}; choose from "
                         f"{', '.join(MODEL_NAMES)}.")


def _check_seed(flag: str, seed: int) -> int:
    return _check_int(flag, seed, 0, MAX_SEED, " (a 32-bit sampler seed)")


def _check_spp(flag: str, spp: int, lo: int = 1) -> int:
    return _check_int(flag, spp, lo, MAX_SPP, " samples per pixel")


def _check_res(res) -> tuple[int, int] | None:
    if not res:
        return None
    from .scene import MAX_PIXELS, MAX_RESOLUTION_SIDE

    w, h = (_check_int("--res", int(v), 1, MAX_RESOLUTION_SIDE, " pixels per side") for v in res)
    if w * h > MAX_PIXELS:
        raise FieldError("--res", f"{w}x{h} is {w * h:,} pixels, above the {MAX_PIXELS:,} limit; use a "
                         "smaller image.")
    return w, h


def _check_maps(supersample: int, shadow_res: int, uv_res: int) -> None:
    _check_int("--supersample", supersample, 1, MAX_SUPERSAMPLE, " (k: k×k rays per pixel)")
    _check_int("--shadow-res", shadow_res, *SHADOW_RES, " texels per side")
    _check_int("--uv-res", uv_res, *UV_RES, " texels per side")


def _check_pass_memory(sc, n_lights: int, supersample: int, shadow_res: int, uv_res: int,
                       model: str | list[str] | None = "auto") -> None:
    """Refuse map sizes whose estimated peak memory (:func:`difftrans.passes.memory.check_memory`,
    calibrated on measured runs) exceeds the share of the machine's available memory; ``model``
    None: the passes are only built (``gbuffer``)."""
    from .passes.memory import check_memory

    uv = "maps" if model is None else "model"
    if model not in (None, "auto"):
        from .render.registry import make_model

        names = [model] if isinstance(model, str) else list(model)
        uv = "model" if any("uv" in make_model(n).passes for n in names) else "none"
    try:
        check_memory(sc.resolution, n_lights, supersample, shadow_res, uv_res, uv=uv)
    except FieldError as exc:
        raise _flagged(exc, {"shadow_resolution": "--shadow-res", "uv_resolution": "--uv-res",
                             "resolution": "--res", "supersample": "--supersample"}) from None


def _flagged(exc: ValueError, flags: dict[str, str]) -> ValueError:
    """A :class:`~difftrans.errors.FieldError` of a field that has a command-line flag, renamed
    to the flag (``steps: …`` → ``--steps: …``); any other error unchanged."""
    if isinstance(exc, FieldError) and exc.field in flags:
        return exc.renamed(flags[exc.field])
    return exc


def _environment(renders: bool = True) -> None:
    """The cache folder (a clear error naming DIFFTRANS_CACHE when it cannot be used), JAX's
    compilation cache in it and, for a command that ``renders``, Mitsuba's variant (a clear error
    naming DIFFTRANS_VARIANT); called by every command before its work."""
    from ._env import enable_jax_compilation_cache, mitsuba
    from .cache import cache_root

    cache_root()
    enable_jax_compilation_cache()
    if renders:
        try:
            mitsuba()
        except EnvironmentProblem:
            raise
        except RuntimeError as exc:  # only raised for a DIFFTRANS_VARIANT that cannot be set
            raise EnvironmentProblem("DIFFTRANS_VARIANT", str(exc)) from None


def _scene(name: str, res):
    from .scene import load_scene

    return load_scene(name, resolution=res)


def _check_model_kind(model: str, sc) -> None:
    """``--model`` must be one for the scene's kind (object or fog)."""
    if model == "auto":
        return
    from .render.registry import MODELS, spec

    want = spec(model).scene_kind
    if want != sc.kind:
        fits = [n for n, m in MODELS.items() if m.scene_kind == sc.kind]
        raise FieldError("--model", f"{model!r} is a model for {want} scenes, but {sc.name!r} is "
                         f"{'an' if sc.kind[0] in 'aeiou' else 'a'} {sc.kind} scene; use one of "
                         f"{', '.join(fits)}, or auto.")


@app.command()
def scenes():
    """List the preset scenes, one line each."""
    from .scene import describe_presets

    rows = describe_presets()
    width = max(len(n) for n, _ in rows)
    for name, desc in rows:
        typer.echo(f"{name:<{width}}  {desc}")


@app.command()
def render(scene: Annotated[str, typer.Argument(help="preset name or scene .toml")],
           out: OutOpt,
           spp: Annotated[str, typer.Option(help="samples per pixel, or 'auto': each light until its "
                                                 "image's noise is under --target")] = "auto",
           target: Annotated[float, typer.Option(help="--spp auto: RMS noise of each image, ΔE*ab")] = defaults.RENDER_NOISE_DE,
           max_spp: Annotated[int, typer.Option("--max-spp", help="--spp auto: the cap per light")] = defaults.SCORE_SPP,
           res: ResOpt = None, seed: Annotated[int, typer.Option(help="sampler seed")] = 0,
           overwrite: OverwriteOpt = False):
    """Render per-light ground truth: one EXR per light, a PNG preview and a manifest (with the spp
    each light reached and why it stopped)."""
    from .imageio import OutputFolder
    from .truth import render_adaptive, render_truth, save_truth

    adaptive, n_spp = _spp_or_auto(spp, max_spp)
    _check_spp("--max-spp" if adaptive else "--spp", n_spp)
    if not (math.isfinite(target) and target > 0):
        raise FieldError("--target", f"the noise target is an RMS ΔE*ab > 0 (e.g. 1.0), got {target!r}.")
    _check_seed("--seed", seed)
    res = _check_res(res)
    _environment()
    folder = OutputFolder(out, "render", overwrite=overwrite)
    sc = _scene(scene, res)
    names = folder.check_names([f"{lt.name}.exr" for lt in sc.lights] + ["preview.png", "manifest.json"])
    truth = (render_adaptive(sc, target=target, max_spp=n_spp, seed=seed) if adaptive
             else render_truth(sc, spp=n_spp, seed=seed))
    folder.begin(names)
    manifest = save_truth(sc, truth, out)
    folder.commit(list(manifest["files"]) + [manifest["preview"], "manifest.json"])
    if adaptive:
        typer.echo("spp per light: " + ", ".join(
            f"{n} {manifest['spp_per_light'][n]} ({manifest['stopped'][n]}, noise "
            f"{manifest['noise_de'][n]:.2f} ΔE*ab)" for n in truth.lights))
    typer.echo(f"{sc.summary()}\nwrote {len(truth.lights)} EXR files, preview.png and manifest.json to {out}")


@app.command()
def gbuffer(scene: Annotated[str, typer.Argument(help="preset name or scene .toml")], out: OutOpt,
            res: ResOpt = None,
            supersample: Annotated[int, typer.Option(help="k: k×k rays per pixel")] = defaults.SUPERSAMPLE,
            shadow_res: Annotated[int, typer.Option(help="light-space map texels per side")] = defaults.SHADOW_RESOLUTION,
            uv_res: Annotated[int, typer.Option(help="UV map texels per side")] = defaults.UV_RESOLUTION,
            lights: Annotated[int, typer.Option(help="how many of the scene's lights (first N)")] = 2,
            overwrite: OverwriteOpt = False):
    """Write every geometry pass as EXR + false-colour PNG (thickness_view, uv, light0_depth, ...)."""
    from .imageio import OutputFolder
    from .passes import PassOptions
    from .passes.debug import write_gbuffer_debug
    from .scene import MAX_LIGHTS

    res = _check_res(res)
    _check_maps(supersample, shadow_res, uv_res)
    _check_int("--lights", lights, 1, MAX_LIGHTS)
    _environment()
    folder = OutputFolder(out, "gbuffer", overwrite=overwrite)
    sc = _scene(scene, res)
    chosen = list(sc.lights[:lights])
    _check_pass_memory(sc, len(chosen), supersample, shadow_res, uv_res, model=None)
    # the writer names its own files: write them aside, then move them in (checked, recorded)
    with folder.staging() as stage:
        names = write_gbuffer_debug(sc, stage, PassOptions(supersample=supersample,
                                                          shadow_resolution=shadow_res,
                                                          uv_resolution=uv_res), lights=chosen)
        folder.install(stage)
    typer.echo(f"wrote {len(names)} buffers to {out}: {', '.join(names)}")


@app.command()
def study(out: OutOpt = "out/study",
          quick: Annotated[bool, typer.Option(help="tiny version (seconds per task)")] = False,
          medium: Annotated[bool, typer.Option(help="a real sweep sized for an evening on 2 cores: skin_sphere x 3 materials and the fog at 64², the failure modes on few scenes")] = False,
          scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address (tcp://host:port)")] = None,
          workers: Annotated[int | None, typer.Option(help="local worker processes (0: in this process)")] = None,
          only: Annotated[list[str] | None, typer.Option(help="run only these experiments (repeat)")] = None,
          res: ResOpt = None,
          score_spp: Annotated[int | None, typer.Option("--score-spp", help="spp of the scoring reference")] = None,
          material: Annotated[list[str] | None, typer.Option(help="materials (repeat; default: all Jensen presets)")] = None,
          every_material: Annotated[bool, typer.Option(help="every material on every scene (default: all on skin_sphere, six on the other scenes)")] = False,
          case: Annotated[list[str] | None, typer.Option(help="only these claim cases, SCENE/MATERIAL (repeat; e.g. skin_sphere/skin1)")] = None,
          scene: Annotated[list[str] | None, typer.Option(help="the object scenes (repeat; the first gets every --material)")] = None,
          family: Annotated[list[str] | None, typer.Option(help="only these model families (repeat; registry names, e.g. lut)")] = None,
          every_family: Annotated[bool, typer.Option(help="fit every family on the other shapes too (default: the slowest three only on the sphere)")] = False,
          report_only: Annotated[bool, typer.Option(help="run nothing: write the table, charts and RESULTS.md from the finished tasks")] = False,
          overwrite: OverwriteOpt = False):
    """Run (or resume) the sweep; write results.csv/.parquet/.json, charts/ and RESULTS.md."""
    from dataclasses import replace

    from .imageio import check_output_folder
    from .study import StudyConfig, run_study

    if quick and medium:
        raise FieldError("--medium", "choose one of --quick and --medium.")
    cfg = StudyConfig.quick_config() if quick else StudyConfig.medium_config() if medium else StudyConfig()
    if res:
        cfg = replace(cfg, res=_check_res(res))
    if score_spp is not None:
        cfg = replace(cfg, score_spp=_check_spp("--score-spp", score_spp, 2))
    if workers is not None:
        _check_int("--workers", workers, 0, 1024)
    if material:
        cfg = replace(cfg, materials=tuple(material))
    if every_material:
        cfg = replace(cfg, other_materials=None)
    if case:
        cfg = replace(cfg, only_cases=tuple(case))
    if scene:
        cfg = replace(cfg, scenes=tuple(scene))
    if family:
        cfg = replace(cfg, families=tuple(family))
    if every_family:
        cfg = replace(cfg, shape_families=None)
    flags = {"materials": "--material", "workers": "--workers", "only": "--only", "res": "--res",
             "score_spp": "--score-spp", "scheduler": "--scheduler", "only_cases": "--case",
             "scenes": "--scene", "families": "--family", "out": "--out"}
    check_output_folder(out)
    _environment()
    try:
        info = run_study(out, cfg, workers=workers, scheduler=scheduler, only=only,
                         report_only=report_only, overwrite=overwrite)
    except ValueError as exc:
        raise _flagged(exc, flags) from None
    typer.echo(f"{info['tasks']} tasks ({info['done']} cached, {info['computed']} computed, "
               f"{len(info['failed'])} failed)\ntable: {info['table']}\nresults: {info['results_md']}")


def _model_list(model: list[str] | None) -> list[str]:
    """``--model`` (repeatable): one name, ``auto`` (the default), or several names to compare."""
    names = list(model or ["auto"])
    _check_models([n for n in names if n != "auto"])
    if "auto" in names and len(names) > 1:
        raise FieldError("--model", "auto already compares every candidate; name the models to "
                         "compare (repeat --model), or auto alone.")
    if len(set(names)) != len(names):
        raise FieldError("--model", f"{names} names a model twice; name each once.")
    return names


def _parse_options(items: list[str] | None, model: str | None = None) -> dict:
    """``key=value`` strings -> dict (values parsed as JSON when possible: 8, true, "x", [1,2]),
    validated against the model's declared options (types, ranges) when ``model`` is given."""
    from .render.registry import option_strings

    try:
        out = option_strings(items)
    except ValueError as exc:
        raise FieldError("--option", f"{exc}") from None
    if model is not None and model not in ("auto", "several"):
        from .render.registry import parse_model_options, spec

        spec(model)  # an unknown --model is named as such, not as an option problem
        try:
            out = parse_model_options(model, out)
        except ValueError as exc:
            raise InputError(f"--option {exc}") from None
    elif model == "auto" and out:
        raise FieldError("--option", "--model auto chooses the options itself; drop --option or "
                         "name a model.")
    elif model == "several" and out:
        raise FieldError("--option", "options apply to one model; with several --model each is "
                         "fitted at its defaults (drop --option, or fit one model).")
    return out


def _model_help() -> str:
    # the names are not listed here: the registry imports JAX, and --help must not wait for it
    return ("a registered model (`difftrans models` lists them with their options) or auto; "
            "options with -o key=value")


@app.command()
def models():
    """List the models, their terms (with sources) and options (a markdown table)."""
    from .render.registry import models_markdown

    typer.echo(models_markdown(), nl=False)


_FIT_FLAGS = {"spp": "--spp", "score_spp": "--score-spp", "steps": "--steps", "optimizer": "--optimizer",
              "restarts": "--restarts", "seed": "--seed", "loss": "--loss", "lr": "--lr",
              "model": "--model", "folds": "--folds", "target": "--target", "margin": "--margin",
              "regularise": "--regularise", "train_directions": "--train-directions",
              "train_directions_spp": "--train-directions-spp"}


def _folds(value: str):
    """``--folds``: a number of folds, 0 (the scene's split) or ``loo``."""
    if value == "loo":
        return value
    try:
        return int(value)
    except ValueError:
        raise FieldError("folds", f"use 0 (the scene's split), a number of folds >= 2, or 'loo', "
                         f"got {value!r}.") from None


def _print_scores(outcome, doc: dict):
    """The headline scores with their intervals, the ceiling and the per-direction looks."""
    if "scores" not in doc:  # a document without scores (nothing was scored)
        return
    sc, ceil = doc["scores"], doc["ceiling"]["debiased"]

    def iv(d):
        return f"{d['estimate']:.3f} [{d['low']:.3f}, {d['high']:.3f}]"

    ref = doc["reference"]
    typer.echo(f"validation: {doc['validation']}; reference {min(ref['spp'])}-{max(ref['spp'])} spp "
               f"({'adaptive' if ref['adaptive'] else 'fixed'}), {ref['truth'].get('integrator', {})}")
    typer.echo(f"look (debiased) {iv(sc['look'])}   ceiling {ceil['value']:.3f}"
               + ("  (below 0.9: raise --score-spp)" if ceil["below_0.9"] else ""))
    typer.echo(f"debiased ΔE*ab {iv(sc['debiased_lab'])} (Lambert "
               f"{doc['lambert']['scores']['debiased_lab']['estimate']:.3f});  plain ΔE00 {iv(sc['plain_de00'])}")
    for g, d in sc["look"]["per_direction"].items():
        typer.echo(f"  {g:<8} look {iv(d)}")
    if doc.get("selection"):
        for r in doc["selection"]["frontier"]:
            mark = "<- chosen" if r["chosen"] else ("best" if r["best"] else "")
            typer.echo(f"  {r['label']:<22} look {iv(r['look'])}  E {r['debiased_lab']['estimate']:7.3f}  "
                       f"E-E_best {iv(r['difference_to_best'])}  {mark}")


@app.command()
def fit(scene: Annotated[str, typer.Argument(help="preset name or scene .toml")], out: OutOpt,
        model: Annotated[list[str] | None, typer.Option(help=_model_help() + "; repeat to fit several and compare them (one report, auto's rule picks params.json)")] = None,
        spp: Annotated[str, typer.Option(help="samples per pixel of the training ground truth, or 'auto': "
                                            "the smallest of 16/64/256 whose held-out look the larger ones do not move")] = str(defaults.TRAIN_SPP),
        score_spp: Annotated[int, typer.Option("--score-spp", help="spp of the scoring reference (the cap when adaptive)")] = defaults.SCORE_SPP,
        res: ResOpt = None,
        steps: Annotated[int, typer.Option(help="iteration cap of each fit (a cap, not a schedule: the fit stops earlier on its convergence test)")] = defaults.STEPS,
        optimizer: Annotated[str, typer.Option(help="auto|lm|lbfgsb|adam|lbfgs; auto: projected Levenberg-Marquardt in box coordinates for linear or small models, L-BFGS-B for large ones")] = defaults.OPTIMIZER,
        restarts: Annotated[int, typer.Option(help="random restarts (fit stability)")] = 0,
        seed: Annotated[int, typer.Option(help="seed of the random restarts")] = 0,
        loss: Annotated[str, typer.Option(help="log|lab|srgb|l2|flip; log (default): squared error of log(1 + exposure x radiance); lab: the score's own debiased CIELAB error (per-light exposure, smooth clip) on the two training halves")] = defaults.LOSS,
        lr: Annotated[float, typer.Option(help="Adam learning rate")] = defaults.LR,
        supersample: Annotated[int, typer.Option(help="k×k sub-samples per pixel")] = defaults.SUPERSAMPLE,
        shadow_res: Annotated[int, typer.Option(help="light-space map texels per side")] = defaults.SHADOW_RESOLUTION,
        uv_res: Annotated[int, typer.Option(help="UV map texels per side")] = defaults.UV_RESOLUTION,
        option: Annotated[list[str] | None, typer.Option("--option", "-o", help="model option key=value (repeat)")] = None,
        quick_selection: Annotated[bool, typer.Option(help="fewer auto candidates")] = False,
        folds: Annotated[str, typer.Option(help="cross-validation folds by light (every light scored once); 0: the scene's split; loo: leave one out")] = str(defaults.FOLDS),
        adaptive: Annotated[bool, typer.Option(help="render scoring references until the look interval is tight (--score-spp is the cap); --no-adaptive: a fixed --score-spp")] = True,
        target: Annotated[float, typer.Option(help="half-width the adaptive references aim for (look score)")] = defaults.TARGET_HALF_WIDTH,
        margin: Annotated[float, typer.Option(help="auto: the cheapest candidate within this debiased ΔE*ab of the best (paired interval)")] = defaults.MARGIN,
        regularise: Annotated[str, typer.Option(help="penalty weights of regularised models (lut): fixed | cv (nested cross-validation per fold)")] = "fixed",
        nest: Annotated[bool, typer.Option(help="also start each fit from its parent family's fit (e.g. lut from wrap, wrap from lambert); --no-nest: its own starts only")] = True,
        train_directions: Annotated[int, typer.Option(help="extra directional lights spread over the sphere that only train (every fold; never scored): e.g. 32 for the learned model")] = 0,
        train_directions_spp: Annotated[int, typer.Option(help="spp of the training directions' ground truth")] = 16,
        overwrite: OverwriteOpt = False):
    """Fit a trick to Mitsuba ground truth; write params.json, report.json and report.md.

    The loss (default log) is the squared error of log(1 + exposure x radiance); --loss lab fits
    the score's own debiased CIELAB error on two independent training renders. Each fit stops when
    its loss stops falling and no first-order descent is left (--steps only caps it). Each family
    also starts from its fitted parent nested into it (at the parameters where it renders the
    parent's image) and never returns a fit whose training loss is above its best start;
    between distinct optima of several starts it chooses on held-out training lights."""
    from .fit import FitConfig, fit_scene, write_outputs
    from .fit.report import fit_output_names
    from .imageio import OutputFolder
    from .passes import PassOptions

    # everything the user typed is checked before any rendering or fitting
    spp_auto, spp = _spp_or_auto(spp, defaults.TRAIN_SPP)
    _check_spp("--spp", spp)
    _check_spp("--score-spp", score_spp, 2)
    _check_int("--steps", steps, 1, MAX_STEPS)
    _check_int("--restarts", restarts, 0, MAX_RESTARTS)
    _check_seed("--seed", seed)
    _check_maps(supersample, shadow_res, uv_res)
    res = _check_res(res)
    try:
        cfg = FitConfig(spp=spp, score_spp=score_spp, steps=steps, optimizer=optimizer,
                        restarts=restarts, seed=seed, loss=loss, lr=lr, folds=_folds(folds),
                        adaptive=adaptive, target=target, margin=margin, regularise=regularise,
                        nest=nest, train_directions=train_directions,
                        train_directions_spp=train_directions_spp,
                        passes=PassOptions(supersample=supersample, shadow_resolution=shadow_res,
                                           uv_resolution=uv_res)).validate()
        models = _model_list(model)
        options = _parse_options(option, models[0] if len(models) == 1 else "several")
    except ValueError as exc:
        raise _flagged(exc, _FIT_FLAGS) from None
    _environment()
    folder = OutputFolder(out, "fit", overwrite=overwrite)
    sc = _scene(scene, res)
    for m in models:
        _check_model_kind(m, sc)
    _check_pass_memory(sc, len(sc.lights), supersample, shadow_res, uv_res,
                       models[0] if len(models) == 1 else models)
    folder.check_names(fit_output_names(lt.name for lt in sc.lights))
    if isinstance(cfg.folds, int) and cfg.folds > len(sc.lights) >= 2:
        typer.echo(f"--folds: {cfg.folds} folds asked, but {sc.name!r} has {len(sc.lights)} lights: "
                   f"{len(sc.lights)} folds (leave-one-out), the most it allows.", err=True)
    notes = {}
    if spp_auto:
        from dataclasses import replace

        from .fit.sensitivity import training_spp_sensitivity

        sens = training_spp_sensitivity(sc, cfg)
        typer.echo(f"training spp: looks {dict(zip(sens['spps'], (round(v, 3) for v in sens['looks']), strict=True))} "
                   f"-> {sens['chosen']} spp", err=True)
        cfg = replace(cfg, spp=sens["chosen"])
        notes["training_spp"] = sens
    outcome = fit_scene(sc, models[0] if len(models) == 1 else models, cfg, options=options,
                        quick_selection=quick_selection)
    outcome.notes.update(notes)
    paths = write_outputs(outcome, out, overwrite=overwrite)
    f = outcome.fit
    typer.echo(f"{sc.summary()}\nmodel {f.model.name}: held-out ΔE00 {f.heldout_mean['delta_e00_mean']:.3f} "
               f"(Lambert {outcome.lambert.heldout_mean['delta_e00_mean']:.3f}, noise floor "
               f"{outcome.data.floor['delta_e00_mean']:.3f})")
    from .fit.report import report_document

    _print_scores(outcome, report_document(outcome))
    typer.echo(f"report: {paths['report']}")
    if f.result.diverged:
        typer.secho(f"diverged: {f.result.reason}; the report holds the best iterate (step "
                    f"{f.result.best_step}). Lower --lr or use --optimizer lbfgs.",
                    fg=typer.colors.YELLOW, err=True)
        raise typer.Exit(EXIT_DIVERGED)


@app.command()
def demo(out: OutOpt = "out/demo",
         steps: Annotated[int, typer.Option(help="optimiser step budget")] = defaults.DEMO["steps"],
         quick: Annotated[bool, typer.Option(help="a smaller job: 32² px, lambert vs wrap vs depthmap (a couple of minutes)")] = False,
         overwrite: OverwriteOpt = False):
    """The default job: fit the skin sphere under a ring of lights with --model auto, export the
    chosen model's GLSL beside the report, and print what to run next."""
    from .export.exporter import export
    from .fit import FitConfig, fit_scene, write_outputs
    from .fit.report import fit_output_names
    from .imageio import OutputFolder
    from .passes import PassOptions
    from .scene import load_scene

    _check_int("--steps", steps, 1, MAX_STEPS)
    d = defaults.DEMO_QUICK if quick else defaults.DEMO
    _environment()
    folder = OutputFolder(out, "fit", overwrite=overwrite)
    sc = load_scene(d["scene"])
    if "res" in d:
        sc = sc.with_resolution(d["res"], d["res"])
    folder.check_names(fit_output_names(lt.name for lt in sc.lights))
    cfg = FitConfig(spp=d["spp"], score_spp=d["score_spp"], steps=steps, folds=d["folds"],
                    passes=PassOptions(shadow_resolution=d["shadow_resolution"],
                                       uv_resolution=d["uv_resolution"]))
    models = list(d.get("models", ["auto"]))
    what = "--model auto" if models == ["auto"] else " ".join(f"--model {m}" for m in models)
    typer.echo(f"demo: {sc.summary()}; fitting {what} ({cfg.folds}-fold cross-validation, "
               f"adaptive references up to {cfg.score_spp} spp)")
    outcome = fit_scene(sc, models if len(models) > 1 else models[0], cfg, quick_selection=True)
    paths = write_outputs(outcome, out, overwrite=overwrite)
    f = outcome.fit
    typer.echo(f"chosen model: {outcome.selection.chosen_label}; held-out ΔE00 "
               f"{f.heldout_mean['delta_e00_mean']:.3f} vs Lambert "
               f"{outcome.lambert.heldout_mean['delta_e00_mean']:.3f}")
    from .fit.report import report_document

    _print_scores(outcome, report_document(outcome))
    params = os.path.join(out, "params.json")
    shaders = export(params, "glsl", out, overwrite=overwrite)
    typer.echo(f"report: {os.path.abspath(paths['report'])}\n"
               f"GLSL: {', '.join(os.path.basename(p) for p in shaders)} in {os.path.abspath(out)}\n"
               f"next: difftrans export {params} --format hlsl --out out/hlsl   (or textures, json, "
               f"gltf --scene {d['scene']});  difftrans fit {d['scene']} --model auto --out out/fit "
               "for the full candidate list")


@app.command("export")
def export_cmd(params: Annotated[str, typer.Argument(help="params.json written by `difftrans fit`")],
               out: OutOpt,
               fmt: Annotated[str, typer.Option("--format", help="glsl|hlsl|textures|json|gltf")],
               scene: Annotated[str | None, typer.Option(
                   "--scene", help="gltf: the scene the params were fitted on (preset name or "
                                   ".toml path; checked against the params' scene hash)")] = None,
               overwrite: OverwriteOpt = False):
    """Export fitted parameters as a GLSL/HLSL shader, lookup textures, engine settings (JSON) or a
    glTF of the scene's mesh with KHR material extensions."""
    from .export import export_command
    from .export.exporter import FORMATS
    from .imageio import check_output_folder

    if fmt not in FORMATS:
        raise FieldError("--format", f"use one of {', '.join(FORMATS)}, got {fmt!r}.")
    if not os.path.isfile(params):
        raise FieldError("params", f"{params!r} is not a file; give the params.json that "
                         "`difftrans fit` wrote.")
    _environment(renders=False)
    check_output_folder(out)
    typer.echo(export_command(params, fmt, out, scene, overwrite))


@app.command()
def bench(out: Annotated[str, typer.Option("--out", help="the result JSON")] = "out/bench.json",
          md: Annotated[str | None, typer.Option("--md", help="also write this BENCHMARKS.md (and its chart)")] = None,
          quick: Annotated[bool, typer.Option(help="tiny sizes (seconds; not meaningful speeds)")] = False,
          model: Annotated[list[str] | None, typer.Option(help="only these models (repeat)")] = None,
          from_json: Annotated[str | None, typer.Option("--from-json", help="only regenerate --md from this JSON")] = None,
          add_to: Annotated[str | None, typer.Option("--add-to", help="measure only --model (and --truth) with this result's configuration and add them to it")] = None,
          truth: Annotated[bool, typer.Option(help="--add-to: also measure the ground-truth table")] = False,
          truth_res: Annotated[int | None, typer.Option("--truth-res", help="--add-to --truth: the adaptive-vs-fixed fits' resolution")] = None,
          overwrite: OverwriteOpt = False):
    """Time every model (forward, value-and-gradient, fits), its GLSL on the GL driver and Mitsuba."""
    from dataclasses import replace

    from .bench import BenchConfig, amend_bench, run_bench
    from .bench.report import json_guard, load_result, markdown_guard, write_markdown

    if add_to:
        load_result(add_to, "--add-to")
        _check_models(model)
        if not model and not truth:
            raise FieldError("--add-to", "name what to measure: --model NAME (repeat) and/or --truth.")
        if truth_res is not None:
            _check_int("--truth-res", truth_res, 8, 1024)
        if md:
            markdown_guard(md, overwrite=overwrite, field="--md")
        command = ("difftrans bench --add-to " + add_to + "".join(f" --model {m}" for m in model or [])
                   + (" --truth" if truth else "") + (f" --truth-res {truth_res}" if truth_res else "")
                   + (f" --md {md}" if md else ""))
        _environment()
        amend_bench(add_to, tuple(model or ()), truth=truth, adaptive_res=truth_res, md=md,
                    command=command, log=lambda s: typer.echo(s, err=True), overwrite=overwrite)
        typer.echo(f"added to {add_to}" + (f"; wrote {md}" if md else ""))
        return

    if from_json:
        if not md:
            raise FieldError("--from-json", "give --md, the document to regenerate.")
        load_result(from_json, "--from-json")
        guard = markdown_guard(md, overwrite=overwrite, field="--md")
        try:
            paths = write_markdown(from_json, md, guard=guard)
        except ValueError as exc:
            raise _flagged(exc, {"from_json": "--from-json"}) from None
        typer.echo(f"wrote {paths['markdown']} and {paths['chart']}")
        return
    cfg = BenchConfig.quick_config() if quick else BenchConfig()
    if model:
        _check_models(model)
        cfg = replace(cfg, models=tuple(model), fit_models=tuple(m for m in cfg.fit_models if m in model),
                      memory_models=tuple(m for m in cfg.memory_models if m in model))
    json_guard(out, overwrite=overwrite, field="--out")
    if md:
        markdown_guard(md, overwrite=overwrite, field="--md")
    command = "difftrans bench" + (" --quick" if quick else "") + "".join(f" --model {m}" for m in model or []) \
        + f" --out {out}" + (f" --md {md}" if md else "")
    _environment()
    try:
        result = run_bench(cfg, out, md=md, command=command, log=lambda s: typer.echo(s, err=True),
                           overwrite=overwrite)
    except ValueError as exc:
        raise _flagged(exc, {"out": "--out", "md": "--md"}) from None
    met = sum(t["met"] for t in result["targets"])
    typer.echo(f"{len(result['models'])} models in {result['seconds']:.0f} s; targets met "
               f"{met}/{len(result['targets'])}\nresults: {out}" + (f"\nreport: {md}" if md else ""))


# ---- errors ----------------------------------------------------------------------------------

#: OSErrors that are always about a path the user gave, never a bug
_PATH_ERRORS = (FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError,
                PermissionError)
#: errno values of the machine, not of the path: a full or read-only disk, an I/O error, a quota
_MACHINE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EROFS, errno.ENOMEM,
                             errno.EMFILE, errno.ENFILE})

#: exit code of each cause
EXIT_INPUT, EXIT_BUG, EXIT_DIVERGED, EXIT_ENVIRONMENT = 2, 1, 3, 4


def _cause(exc: BaseException) -> str:
    """``input``, ``environment`` or ``bug`` (see the module docstring)."""
    if isinstance(exc, EnvironmentProblem | MemoryError | ConnectionError | TimeoutError):
        return "environment"
    if isinstance(exc, OSError):
        if exc.errno in _MACHINE_ERRNOS:
            return "environment"
        return "input" if isinstance(exc, _PATH_ERRORS) or exc.filename is not None else "bug"
    return "input" if isinstance(exc, InputError) else "bug"


def _message(exc: BaseException) -> str:
    if isinstance(exc, KeyError) and len(exc.args) == 1 and isinstance(exc.args[0], str):
        msg = exc.args[0]
    elif isinstance(exc, OSError) and exc.errno in _MACHINE_ERRNOS:
        where = f" writing {exc.filename}" if exc.filename is not None else ""
        msg = (f"disk: {exc.strerror or type(exc).__name__}{where}; free space (or use another "
               "--out / DIFFTRANS_CACHE) and rerun: finished work is kept.")
    elif isinstance(exc, MemoryError):
        msg = ("memory: the machine ran out of memory; lower --res, --shadow-res, --uv-res or "
               "--supersample, or free memory, and rerun.")
    elif isinstance(exc, OSError) and exc.filename is not None:
        target = f" -> {exc.filename2}" if exc.filename2 is not None else ""
        msg = (f"{exc.filename}{target}: {exc.strerror or type(exc).__name__}; check the path and "
               "its permissions.")
    else:
        msg = str(exc) or type(exc).__name__
    return " ".join(line.strip() for line in msg.strip().splitlines())


def _write_log(exc: BaseException, argv) -> str | None:
    """Write the traceback of ``exc`` to a new log file; its path, or None when none could be
    written (under ``<cache>/logs``, else the temporary folder)."""
    import datetime
    import tempfile
    import traceback

    from . import __version__

    folders = []
    try:
        from .cache import cache_root

        folders.append(os.path.join(cache_root(), "logs"))
    except Exception:  # the cache folder is itself the problem: the temporary folder will do
        pass
    folders.append(tempfile.gettempdir())
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    text = (f"difftrans {__version__}, Python {sys.version.split()[0]}\n"
            f"command: difftrans {' '.join(argv if argv is not None else sys.argv[1:])}\n\n"
            + "".join(traceback.format_exception(exc)))
    for folder in folders:
        try:
            os.makedirs(folder, exist_ok=True)
            path = os.path.join(folder, f"difftrans-error-{stamp}-{os.getpid()}.log")
            with open(path, "w", encoding="utf-8") as f:
                f.write(text)
            return path
        except OSError:
            continue
    return None


def _report(exc: BaseException, argv) -> int:
    """Print one line for ``exc``; returns the exit code of its cause (:func:`_cause`)."""
    cause = _cause(exc)
    if cause != "bug":
        typer.secho(f"error: {_message(exc)}", fg=typer.colors.RED, err=True)
        return EXIT_INPUT if cause == "input" else EXIT_ENVIRONMENT
    path = _write_log(exc, argv)
    where = (f"the traceback is in {path}" if path else "no log file could be written; the "
             "traceback follows")
    typer.secho(f"error: unexpected {type(exc).__name__}: {_message(exc)} (a bug in difftrans or an "
                f"unforeseen environment problem); {where}. Please include it in a bug report.",
                fg=typer.colors.RED, err=True)
    if path is None:
        import traceback

        traceback.print_exception(exc)
    return 1


def main(argv=None):
    """Run the command line; returns 0, or raises SystemExit with the exit code (see the module
    docstring)."""
    from ._env import quiet_xla_logs

    quiet_xla_logs()  # before anything loads jaxlib
    try:
        app(args=argv, prog_name="difftrans")
    except SystemExit as exc:
        if exc.code not in (0, None):
            raise
    except KeyboardInterrupt:
        typer.secho("interrupted", err=True)
        raise SystemExit(130) from None
    except Exception as exc:  # every failure ends as one line and an exit code, never a traceback
        raise SystemExit(_report(exc, argv)) from None
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
