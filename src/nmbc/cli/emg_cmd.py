"""``nmbc emg``: process raw EMG into envelopes, fit MVC peaks, check channel quality."""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import typer
from rich.table import Table as RichTable

from nmbc.cli._common import console, err_console, print_json
from nmbc.errors import ConfigError, DataError

emg_app = typer.Typer(
    name="emg",
    help="EMG input stage: envelopes, MVC normalisation, channel quality.",
    no_args_is_help=True,
)

_BAND = typer.Option(
    None, "--band", help="Band-pass cut-offs LOW HIGH in Hz (default 20 450).", show_default=False
)
_NO_BAND = typer.Option(False, "--no-band", help="No band-pass (EMG filtered in hardware).")
_LOWPASS = typer.Option(None, "--lowpass", help="Envelope low-pass cut-off in Hz (default 6).")
_ORDER = typer.Option(None, "--order", help="Butterworth order N of both filters (default 2).")
_CAUSAL = typer.Option(
    None,
    "--causal/--zero-phase",
    help="Causal filters as in real time, or zero-phase offline (default zero-phase).",
    show_default=False,
)
_ENVELOPES = typer.Option(
    None,
    "--envelopes/--raw",
    help="The input holds processed envelopes (pass through) or raw EMG. By default the "
    "samples decide (sign, mean/SD, spectrum; a header nmbc_emg_stage=envelope); rectified or "
    "ambiguous input is refused.",
    show_default=False,
)
_CHANNELS = typer.Option(
    None, "--channels", help="Comma-separated channels to keep, in order (default: all)."
)
_SETTINGS = typer.Option(
    None,
    "--settings",
    help="TOML file with an [emg.processing] table (or [emg] section) to start from.",
)
_WINDOW = typer.Option(None, "--mvc-window", help="MVC moving-average window in s (default 0.5).")


def _channels(text: str | None) -> list[str] | None:
    if text is None:
        return None
    names = [c.strip() for c in text.split(",") if c.strip()]
    if not names:
        raise ConfigError("--channels: give at least one channel name")
    return names


def _base_settings(path: Path | None):
    from nmbc.emg import EmgSettings, load_emg_section, settings_from_dict

    if path is None:
        return EmgSettings()
    import tomllib

    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    if "emg" in doc:
        return load_emg_section(path).processing
    if "processing" in doc:
        return settings_from_dict(doc["processing"], where=f"{path}: processing")
    return settings_from_dict(doc, where=str(path))


def _settings(
    base,
    band: tuple[float, float] | None,
    no_band: bool,
    lowpass: float | None,
    order: int | None,
    causal: bool | None,
    mvc_window: float | None,
):
    changes: dict[str, Any] = {}
    if band is not None and no_band:
        raise ConfigError("--band and --no-band contradict each other")
    if band is not None:
        changes["band_hz"] = tuple(band)
    if no_band:
        changes["band_hz"] = None
    if lowpass is not None:
        changes["lowpass_hz"] = lowpass
    if order is not None:
        changes["band_order"] = order
        changes["lowpass_order"] = order
    if causal is not None:
        changes["mode"] = "causal" if causal else "zero-phase"
    if mvc_window is not None:
        changes["mvc_window_s"] = mvc_window
    return base.with_changes(**changes) if changes else base


def _kind(rec, envelopes: bool | None) -> tuple[str, str]:
    from nmbc.emg.recording import detect_input_kind

    if envelopes is True:
        return "envelope", "--envelopes given"
    if envelopes is False:
        return "raw", "--raw given"
    return detect_input_kind(rec)


@contextmanager
def _own_warnings() -> Iterator[None]:
    # The processor logs what it notes (values above one, a processed-looking input filtered
    # as raw); this command prints those itself, once, in its own words.
    lg = logging.getLogger("nmbc.emg.processor")
    old = lg.level
    lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        lg.setLevel(old)


def _say(msg: str) -> None:
    # What was done goes to stderr so that --json output stays clean on stdout.
    err_console.print(msg, highlight=False, markup=False, soft_wrap=True)


_FILTER_KEYS = (
    "input",
    "offset",
    "causal_offset_window_s",
    "band_hz",
    "band_order",
    "nyquist_cap",
    "rectify",
    "lowpass_hz",
    "lowpass_order",
    "floor_zero",
    "mvc_window_s",
)


def _check_same_chain(section_settings, settings, path: Path) -> None:
    a, b = section_settings.model_dump(), settings.model_dump()
    diff = [k for k in _FILTER_KEYS if a[k] != b[k]]
    if diff:
        raise ConfigError(
            f"{path}: the MVC peaks were made with other processing settings than this run "
            f"({', '.join(f'{k}: {a[k]} there, {b[k]} here' for k in diff)}); "
            "use the same settings or refit the peaks"
        )


def _fit_or_load_mvc(
    mvc_files: list[Path], settings, kind: str, channels, above_one: str | None, envelopes
):
    """Peaks from TOML sections and/or MVC recordings. Returns (peaks, above_one, settings)."""
    from nmbc.emg import MvcNormaliser, load_emg, load_emg_section

    tomls = [p for p in mvc_files if p.suffix.lower() == ".toml"]
    recs = [p for p in mvc_files if p.suffix.lower() != ".toml"]
    if tomls and recs:
        raise ConfigError("--mvc: give either MVC recordings or one peaks file (.toml), not both")
    if len(tomls) > 1:
        raise ConfigError("--mvc: give one peaks file (.toml)")
    if tomls:
        sec = load_emg_section(tomls[0])
        _check_same_chain(sec.processing, settings, tomls[0])
        if sec.processing.mode != settings.mode:
            _say(
                f"note: MVC peaks in {tomls[0]} were made {sec.processing.mode}, this run is "
                f"{settings.mode}; the gain is the file's"
            )
        _say(f"MVC peaks: {tomls[0]} ({len(sec.mvc)} channels)")
        return dict(sec.mvc), above_one or sec.above_one, settings
    loaded = []
    for p in recs:
        rec = load_emg(p, channels)
        k, reason = _kind(rec, envelopes)
        if k != kind:
            raise DataError(
                f"MVC recording is {k} ({reason}) but the input is {kind}: process both the same "
                "way (--raw or --envelopes)",
                p,
            )
        loaded.append(rec)
    norm = MvcNormaliser(settings, above_one=above_one or "keep").fit(loaded)
    for d in norm.details_.values():
        _say(
            f"MVC peak {d.channel}: {d.peak:.6g} from {d.source} ({d.start_s:.3f}–{d.end_s:.3f} s)"
        )
    return dict(norm.peaks_), above_one or "keep", settings


def _process(
    input: Path,
    output: Path,
    mvc: list[Path] | None,
    band,
    no_band,
    lowpass,
    order,
    causal,
    envelopes,
    channels,
    settings_file,
    above_one,
    mvc_window,
    output_rate,
) -> dict[str, Any]:
    from nmbc.emg import EmgProcessor, load_emg
    from nmbc.emg.output import write_result

    chans = _channels(channels)
    rec = load_emg(input, chans)
    kind, reason = _kind(rec, envelopes)
    _say(f"{input}: {len(rec.names)} channels at {rec.rate:g} Hz, {rec.duration:.3f} s")
    _say(
        f"input: {'processed envelopes, passed through' if kind == 'envelope' else 'raw EMG'} "
        f"({reason})"
    )
    base = _base_settings(settings_file).with_changes(input=kind)
    settings = _settings(base, band, no_band, lowpass, order, causal, mvc_window)
    peaks = None
    policy = above_one or "keep"
    if mvc:
        peaks, policy, settings = _fit_or_load_mvc(mvc, settings, kind, chans, above_one, envelopes)
    proc = EmgProcessor(settings, peaks, above_one=policy)
    with _own_warnings():
        result = proc.process(rec)
    for note in result.notes:
        if note.startswith("filtering as raw EMG"):
            _say(f"WARNING: {note}" + (" (--raw given)" if envelopes is False else ""))
    if result.design is not None:
        d = result.design
        band_txt = "off" if d.band_hz is None else f"{d.band_hz[0]:g}–{d.band_hz[1]:g} Hz"
        if d.band_capped:
            band_txt += f" ({d.notes[0]})"
        lp_txt = "off" if d.lowpass_hz is None else f"{d.lowpass_hz:g} Hz"
        _say(
            f"chain ({result.mode}): offset removed, band-pass {band_txt}, "
            f"{'rectified' if settings.rectify else 'not rectified'}, low-pass {lp_txt}"
        )
    if peaks is None and kind == "envelope":
        _say("values passed through unchanged (no --mvc: not normalised again)")
    elif peaks is None:
        _say("not normalised (no --mvc): envelopes are in the input's units")
    summary = result.above_one_summary() if peaks is not None else {}
    for ch, s in summary.items():
        if s["samples"]:
            _say(
                f"warning: {ch}: {s['samples']} samples above 1 ({100 * s['fraction']:.2f} %), "
                f"{'clipped to 1' if policy == 'clip' else 'kept'}"
            )
    from nmbc.emg.output import safe_labels

    for old, new in zip(result.names, safe_labels(result.names), strict=True):
        if old != new:
            _say(f"channel '{old}' written as '{new}' (no whitespace in .sto labels)")
    write_result(output, result, output_rate=output_rate)
    _say(f"wrote {output}")
    return {
        "input": str(input),
        "output": str(output),
        "input_kind": kind,
        "input_kind_reason": reason,
        "record": result.record(),
        "above_one": summary,
    }


@emg_app.command("process")
def process_cmd(
    input: Path = typer.Argument(..., help="Raw EMG or envelopes: .sto, .mot or .c3d."),
    output: Path = typer.Option(..., "--output", "-o", help="Envelopes file to write (.sto)."),
    mvc: list[Path] = typer.Option(
        None,
        "--mvc",
        help="MVC recording (repeat for several), or a peaks file (.toml) from `nmbc emg mvc` "
        "or a subject file with an [emg] section.",
    ),
    band: tuple[float, float] = _BAND,
    no_band: bool = _NO_BAND,
    lowpass: float = _LOWPASS,
    order: int = _ORDER,
    causal: bool = _CAUSAL,
    envelopes: bool = _ENVELOPES,
    channels: str = _CHANNELS,
    settings: Path = _SETTINGS,
    above_one: str = typer.Option(
        None, "--above-one", help="Normalised values above 1: keep (default) or clip."
    ),
    mvc_window: float = _WINDOW,
    output_rate: float = typer.Option(
        None, "--output-rate", help="Keep every n-th sample to write at this rate (Hz)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print what was done as JSON."),
) -> None:
    """Raw EMG → envelopes (normalised to MVC if --mvc); settings and peaks go in the header."""
    if above_one is not None and above_one not in ("keep", "clip"):
        raise ConfigError(f"--above-one must be keep or clip, got '{above_one}'")
    info = _process(
        input,
        output,
        mvc,
        band,
        no_band,
        lowpass,
        order,
        causal,
        envelopes,
        channels,
        settings,
        above_one,
        mvc_window,
        output_rate,
    )
    if as_json:
        print_json(info)


@emg_app.command("mvc")
def mvc_cmd(
    files: list[Path] = typer.Argument(..., help="MVC recordings (.sto, .mot, .c3d)."),
    output: Path = typer.Option(..., "--output", "-o", help="Peaks file to write (.toml)."),
    band: tuple[float, float] = _BAND,
    no_band: bool = _NO_BAND,
    lowpass: float = _LOWPASS,
    order: int = _ORDER,
    causal: bool = _CAUSAL,
    envelopes: bool = _ENVELOPES,
    channels: str = _CHANNELS,
    settings: Path = _SETTINGS,
    above_one: str = typer.Option(
        "keep", "--above-one", help="Policy stored with the peaks: keep or clip."
    ),
    mvc_window: float = _WINDOW,
    as_json: bool = typer.Option(False, "--json", help="Print the peaks as JSON."),
) -> None:
    """Fit MVC peaks (peak of the moving-averaged envelope) and write an [emg] section."""
    from nmbc.emg import MvcNormaliser, load_emg

    if above_one not in ("keep", "clip"):
        raise ConfigError(f"--above-one must be keep or clip, got '{above_one}'")
    chans = _channels(channels)
    recs, kinds = [], set()
    for p in files:
        rec = load_emg(p, chans)
        kind, reason = _kind(rec, envelopes)
        _say(f"{p}: {len(rec.names)} channels at {rec.rate:g} Hz, {kind} ({reason})")
        recs.append(rec)
        kinds.add(kind)
    if len(kinds) > 1:
        raise DataError("the MVC recordings mix raw EMG and envelopes: give --raw or --envelopes")
    base = _base_settings(settings).with_changes(input=kinds.pop())
    s = _settings(base, band, no_band, lowpass, order, causal, mvc_window)
    norm = MvcNormaliser(s, above_one=above_one).fit(recs)  # type: ignore[arg-type]
    norm.save(output)
    rows = [
        {"channel": d.channel, "peak": d.peak, "source": d.source, "window_s": [d.start_s, d.end_s]}
        for d in norm.details_.values()
    ]
    if as_json:
        print_json({"output": str(output), "peaks": rows, "settings": s.to_dict()})
        return
    tab = RichTable("channel", "MVC peak", "from", "window (s)", box=None)
    for r in rows:
        tab.add_row(
            r["channel"],
            f"{r['peak']:.6g}",
            str(r["source"]),
            f"{r['window_s'][0]:.3f}–{r['window_s'][1]:.3f}",
        )
    console.print(tab)
    console.print(f"wrote {output}", highlight=False)


def _spans(spans: list, limit: int = 3) -> str:
    if not spans:
        return ""
    txt = ", ".join(f"{a:.3f}–{b:.3f}" for a, b in spans[:limit])
    return txt + (f" (+{len(spans) - limit} more)" if len(spans) > limit else "")


@emg_app.command("quality")
def quality_cmd(
    input: Path = typer.Argument(..., help="Raw EMG: .sto, .mot or .c3d."),
    channels: str = _CHANNELS,
    rail: float = typer.Option(
        None, "--rail", help="Known saturation level ± in the data's units (V for C3D)."
    ),
    window: float = typer.Option(0.05, "--window", help="Window of the flat check, s."),
    as_json: bool = typer.Option(False, "--json", help="Print the report as JSON."),
) -> None:
    """Flat or disconnected channels, saturation and mains interference, with time spans."""
    from nmbc.emg import QualitySettings, load_emg, quality_report

    rec = load_emg(input, _channels(channels))
    volts = all(u == "V" for u in rec.units)
    qs = QualitySettings(window_s=window, rail=rail, flat_abs=0.5e-6 if volts else 0.0)
    report = quality_report(rec, settings=qs)
    info = report.to_dict()
    if as_json:
        print_json(info)
        return
    console.print(
        f"[bold]{input}[/]  {len(rec.names)} channels, {rec.rate:g} Hz, {rec.duration:.3f} s",
        highlight=False,
    )
    for n in report.notes:
        console.print(f"note: {n}", highlight=False)
    tab = RichTable("channel", "status", "flat (s)", "clipping (s)", "mains", box=None)
    for c in report.channels:
        mains = ""
        if c.mains_hz is not None:
            mains = (
                f"{c.mains_hz:g} Hz, amplitude {c.mains_amplitude:.3g} "
                f"({100 * c.mains_fraction:.1f} % of power) {_spans(list(c.mains_spans))}"
            )
        status = "ok" if c.ok else ", ".join(c.issues)
        tab.add_row(c.name, status, _spans(list(c.flat_spans)), _spans(list(c.clip_spans)), mains)
    console.print(tab)


@emg_app.command("design")
def design_cmd(
    rate: float = typer.Option(..., "--rate", help="Sampling rate of the EMG, Hz."),
    band: tuple[float, float] = _BAND,
    no_band: bool = _NO_BAND,
    lowpass: float = _LOWPASS,
    order: int = _ORDER,
    settings: Path = _SETTINGS,
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Show the filters the chain uses at a rate: cut-offs, gains, causal envelope delay."""
    from nmbc.emg.filters import design_chain, envelope_delay, frequency_response

    s = _settings(_base_settings(settings), band, no_band, lowpass, order, None, None)
    d = design_chain(s, rate)
    for note in d.notes:
        _say(f"note: {note}")
    info: dict[str, Any] = {"rate_hz": rate, "settings": s.to_dict(), "effective": d.effective()}
    if d.band_sos is not None:
        lo, hi = d.band_hz
        h = frequency_response(d.band_sos, rate, [lo, hi])
        info["band_gain_db_at_cutoffs"] = {
            "causal": [20 * math.log10(abs(v)) for v in h],
            "zero_phase": [40 * math.log10(abs(v)) for v in h],
        }
    if d.lowpass_sos is not None:
        h = frequency_response(d.lowpass_sos, rate, [d.lowpass_hz])
        info["lowpass_gain_db_at_cutoff"] = {
            "causal": 20 * math.log10(abs(h[0])),
            "zero_phase": 40 * math.log10(abs(h[0])),
        }
        info["causal_envelope_delay_ms_at_1hz"] = 1000 * envelope_delay(d.lowpass_sos, rate, 1.0)
    if as_json:
        print_json(info)
        return
    for k, v in info.items():
        console.print(f"{k}: {v}", highlight=False)


def register(app: typer.Typer) -> None:
    """Add the ``emg`` command group."""
    app.add_typer(emg_app, name="emg")
