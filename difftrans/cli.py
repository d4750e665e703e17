"""The ``difftrans`` command line: argument parsing only; every command calls the public API."""

from __future__ import annotations

import sys
from typing import Annotated

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Fit real-time subsurface-scattering tricks to Mitsuba 3 ground truth.")

ResOpt = Annotated[tuple[int, int] | None, typer.Option("--res", help="image size W H (pixels)")]
OutOpt = Annotated[str, typer.Option("--out", help="output folder")]


def _fail(exc: Exception):
    typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def _scene(name: str, res):
    from .scene import load_scene

    return load_scene(name, resolution=tuple(res) if res else None)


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
           out: OutOpt, spp: Annotated[int, typer.Option(help="samples per pixel")] = 64,
           res: ResOpt = None, seed: Annotated[int, typer.Option(help="sampler seed")] = 0):
    """Render per-light ground truth: one EXR per light, a PNG preview and a manifest."""
    from .truth import render_truth, save_truth

    try:
        sc = _scene(scene, res)
        truth = render_truth(sc, spp=spp, seed=seed)
        save_truth(sc, truth, out)
    except (ValueError, KeyError, FileNotFoundError) as exc:
        _fail(exc)
    typer.echo(f"{sc.summary()}\nwrote {len(truth.lights)} EXR files, preview.png and manifest.json to {out}")


@app.command()
def gbuffer(scene: Annotated[str, typer.Argument(help="preset name or scene .toml")], out: OutOpt,
            res: ResOpt = None,
            supersample: Annotated[int, typer.Option(help="k: k×k rays per pixel")] = 1,
            shadow_res: Annotated[int, typer.Option(help="light-space map texels per side")] = 512,
            uv_res: Annotated[int, typer.Option(help="UV map texels per side")] = 256,
            lights: Annotated[int, typer.Option(help="how many of the scene's lights (first N)")] = 2):
    """Write every geometry pass as EXR + false-colour PNG (thickness_view, uv, light0_depth, ...)."""
    from .render.debug import write_gbuffer_debug
    from .render.passes import PassOptions

    try:
        sc = _scene(scene, res)
        names = write_gbuffer_debug(sc, out, PassOptions(supersample=supersample,
                                                        shadow_resolution=shadow_res,
                                                        uv_resolution=uv_res),
                                    lights=list(sc.lights[:lights]))
    except (ValueError, KeyError, FileNotFoundError) as exc:
        _fail(exc)
    typer.echo(f"wrote {len(names)} buffers to {out}: {', '.join(names)}")


def main(argv=None):
    try:
        app(args=argv, prog_name="difftrans")
    except SystemExit as exc:
        if exc.code not in (0, None):
            raise
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
