"""A session: a person's model on live streams, assisting, recorded (what ``nmbc run`` runs).

:class:`Session` assembles a :class:`~nmbc.runtime.loop.RealtimeLoop` from a subject, the names
of its EMG and joint-angle streams, the support ratio, the safety settings, a recording folder
and, if asked, the simulated actuator, in the order that keeps a run safe: every setting checked
first, the recording folder checked before anything slow, the model built and compiled before
the streams are opened, the safety limits the most restrictive of the file and the options::

    from nmbc.runtime import Session

    with Session("subject.toml", emg_stream="walk36_emg", angle_stream="walk36_angles",
                 support_ratio=0.3, record="rec/walk36", simulate_actuator=True) as s:
        report = s.run(duration=60)

The streams can also be given as objects (``sources=``, e.g. the simulated ones of
:mod:`nmbc.runtime.simulated`), with a simulated ``clock=`` (``tests/runtime/test_session.py``).
"""

from __future__ import annotations

import logging
import math
import platform
import sys
from collections.abc import Mapping, Sequence
from os import PathLike
from pathlib import Path
from typing import Any

from nmbc.errors import ConfigError
from nmbc.runtime import actuator as actuator_mod
from nmbc.runtime import lsl, stages
from nmbc.runtime import online as online_mod
from nmbc.runtime.clock import MonotonicClock, realtime_priority
from nmbc.runtime.loop import AuxInput, LoopConfig, RealtimeLoop
from nmbc.runtime.protocols import Clock, SampleSink, SampleSource
from nmbc.runtime.recording import RecordingWriter
from nmbc.runtime.report import LoopReport
from nmbc.runtime.safety_config import (
    SafetyConfig,
    SafetySource,
    effective_safety_config,
    load_safety_config,
)

__all__ = ["Session"]

log = logging.getLogger(__name__)

EXO_CONDITIONS = ("assisted", "non-assisted")


class Session:
    """One run of the runtime: built by :meth:`open`, run by :meth:`run` (see the module).

    Parameters
    ----------
    subject
        The person's subject file (or a loaded :class:`~nmbc.model.subject.Subject`).
    emg_stream, angle_stream
        Names of the LSL streams (EMG: type ``EMG``; angles: type ``angle_type``).
    support_ratio
        Command = ratio × biological torque (0..1); 0 is a dry run that commands zero.
    record
        A new folder to record everything into, or ``None``.
    simulate_actuator
        Run the PD + DOB controller on the simulated SEA every tick.
    safety
        Safety settings: a ``[safety]`` file, a :class:`~nmbc.runtime.SafetyConfig`, or
        ``None`` (the defaults).
    limit_nm, rate_limit_nm_s
        ±limit (N·m) and rate limit (N·m/s); with a safety file, the more restrictive of the
        file's and these is used (they can tighten the file, never loosen it).
    assist
        The assisted degrees of freedom (default: the model's ankles).
    model_rate_hz
        A fixed model rate, or ``None``: once per joint-angle frame.
    rate_hz
        The command loop's rate.
    emg_input
        ``"auto"`` (from the stream's ``desc/nmbc/processing``, else raw), ``"raw"`` or
        ``"envelope"``.
    emg_map, angle_map
        Stream channel label → the subject's channel or coordinate name.
    angle_units
        Unit of angle channels that declare none: ``"auto"`` (refused), ``"deg"``, ``"rad"``.
    angle_type
        LSL type of the angle stream (``None``: any).
    emg_source_id, angle_source_id
        Source ids, to pick one of several streams that share a name.
    outlet_prefix
        Outlets are ``PREFIX_torque_biological``, ``PREFIX_command``, ``PREFIX_actuator``.
    command_path
        ``"auto"`` (compiled when every stage allows it), ``"compiled"`` or ``"python"``.
        An ensemble subject runs the Python path (its members are stepped from Python).
    online
        Online calibration (``nmbc run --calibrate-online``): the keyword arguments of
        :func:`nmbc.runtime.online.build_online_calibration` (``torque_stream`` for its source).
    band_strictness, band_release_s
        An ensemble subject's band-aware assistance (:mod:`nmbc.control.band_rule`): ``κ``
        (0: assist the mean alone) and the release time in s.
    resolve_timeout
        Seconds to find each stream.
    exo_condition, name
        For the recording (default condition: ``assisted`` when the ratio is above 0).
    actuator_config
        Control configuration (TOML) for the simulated actuator.
    realtime, cpu
        Ask for ``SCHED_FIFO`` for the loop thread (refused quietly without the right) and
        pin it to a CPU, for the run.
    loop_options
        Further :class:`~nmbc.runtime.LoopConfig` settings.
    sources
        ``(emg_source, angle_source)`` objects instead of LSL streams (with ``clock``).
    clock
        The loop's clock (default: the real one).
    sinks
        Objects instead of LSL outlets, by ``"torque_biological"``, ``"command"``,
        ``"actuator"``; with ``outlets=False`` the others are not created.
    outlets
        Create LSL outlets for the outputs that ``sinks`` does not give.
    emg_stage, model, assistance, actuator
        Stages given as objects instead of built from the subject.
    controller_design
        The simulated actuator's controller design, already made (skips the passivity search).
    aux_inputs
        Further streams the loop pulls and hands on (:class:`~nmbc.runtime.loop.AuxInput`).
    session_info
        More keys for the recording's ``session.json``.
    names
        How parameters are called in error messages (``nmbc run`` passes its option names).
    """

    def __init__(
        self,
        subject: str | PathLike[str] | Any,
        *,
        emg_stream: str | None = None,
        angle_stream: str | None = None,
        support_ratio: float = 0.0,
        record: str | PathLike[str] | None = None,
        simulate_actuator: bool = False,
        safety: str | PathLike[str] | SafetyConfig | None = None,
        limit_nm: float | None = None,
        rate_limit_nm_s: float | None = None,
        assist: Sequence[str] | None = None,
        model_rate_hz: float | None = None,
        rate_hz: float = 1000.0,
        emg_input: str = "auto",
        emg_map: Mapping[str, str] | None = None,
        angle_map: Mapping[str, str] | None = None,
        angle_units: str = "auto",
        angle_type: str | None = "MoCap",
        emg_source_id: str | None = None,
        angle_source_id: str | None = None,
        outlet_prefix: str = "nmbc",
        command_path: str = "auto",
        resolve_timeout: float = 5.0,
        exo_condition: str | None = None,
        name: str | None = None,
        actuator_config: str | PathLike[str] | None = None,
        realtime: bool = False,
        cpu: int | None = None,
        loop_options: Mapping[str, Any] | None = None,
        sources: tuple[SampleSource, SampleSource] | None = None,
        clock: Clock | None = None,
        sinks: Mapping[str, SampleSink] | None = None,
        outlets: bool = True,
        emg_stage: Any = None,
        model: Any = None,
        assistance: Any = None,
        actuator: Any = None,
        controller_design: Any = None,
        aux_inputs: Sequence[AuxInput] = (),
        session_info: Mapping[str, Any] | None = None,
        names: Mapping[str, str] | None = None,
        band_strictness: float = 1.0,
        band_release_s: float = 0.5,
        online: Mapping[str, Any] | None = None,
    ) -> None:
        self.subject = subject
        self.online = dict(online) if online else None
        self.calibrator: Any = None
        self.band_strictness, self.band_release_s = band_strictness, band_release_s
        self.emg_stream, self.angle_stream = emg_stream, angle_stream
        self.support_ratio = support_ratio
        self.record = None if record is None else Path(record)
        self.simulate_actuator = simulate_actuator
        self.safety = safety
        self.limit_nm, self.rate_limit_nm_s = limit_nm, rate_limit_nm_s
        self.assist = None if assist is None else tuple(assist)
        self.model_rate_hz = model_rate_hz
        self.rate_hz = rate_hz
        self.emg_input = emg_input
        self.emg_map, self.angle_map = dict(emg_map or {}), dict(angle_map or {})
        self.angle_units = angle_units
        self.angle_type = angle_type
        self.emg_source_id, self.angle_source_id = emg_source_id, angle_source_id
        self.outlet_prefix = outlet_prefix
        self.command_path = command_path
        self.resolve_timeout = resolve_timeout
        self.exo_condition, self.name = exo_condition, name
        self.actuator_config = actuator_config
        self.realtime, self.cpu = realtime, cpu
        self.loop_options = dict(loop_options or {})
        self.sources, self.clock, self.sinks, self.outlets = sources, clock, sinks, outlets
        self.emg_stage, self.model = emg_stage, model
        self.assistance, self.actuator = assistance, actuator
        self.controller_design = controller_design
        self.aux_inputs = tuple(aux_inputs)
        self.session_info = dict(session_info or {})
        self.names = dict(names or {})
        # Set by open():
        self.loop: RealtimeLoop | None = None
        self.dofs: tuple[str, ...] = ()
        self.safety_config: SafetyConfig | None = None
        self.safety_sources: dict[str, SafetySource] = {}
        self.emg_input_kind = ""
        self._opened: list[Any] = []

    # ------------------------------------------------------------- checking
    def _n(self, param: str) -> str:
        return self.names.get(param, param)

    def _range(self, value: float, lo: float, hi: float, param: str, unit: str = "") -> None:
        if not (math.isfinite(value) and lo <= value <= hi):
            raise ConfigError(
                f"{self._n(param)} must be between {lo:g} and {hi:g}{unit}, got {value:g}"
            )

    def check(self) -> None:
        """Check every setting (no file is read): a :class:`~nmbc.errors.ConfigError` names the
        parameter (as :attr:`names` calls it) and the value."""
        self._range(self.support_ratio, 0.0, 1.0, "support_ratio")
        self._range(self.band_strictness, 0.0, 10.0, "band_strictness")
        self._range(self.band_release_s, 1e-3, 60.0, "band_release_s", " s")
        if self.online is not None and not (
            self.online.get("torque_stream") or self.online.get("torque_source") is not None
        ):
            raise ConfigError(
                f"{self._n('calibrate_online')} needs {self._n('torque_stream')} (the inverse-"
                "dynamics torque stream to calibrate against)"
            )
        if self.command_path not in ("auto", "compiled", "python"):
            raise ConfigError(
                f"{self._n('command_path')} must be auto, compiled or python, got "
                f"{self.command_path!r}"
            )
        if self.limit_nm is not None:
            self._range(self.limit_nm, 1e-9, 100.0, "limit_nm", " N·m")
        self._range(self.rate_hz, 1.0, 10000.0, "rate_hz", " Hz")
        r = self.rate_limit_nm_s
        if r is not None and not (math.isfinite(r) and r > 0):
            raise ConfigError(
                f"{self._n('rate_limit_nm_s')} must be a positive number of N·m/s, got {r:g}"
            )
        m = self.model_rate_hz
        if m is not None and not (math.isfinite(m) and 0 < m <= self.rate_hz):
            raise ConfigError(
                f"{self._n('model_rate_hz')} must be between 0 and {self._n('rate_hz')} "
                f"({self.rate_hz:g} Hz), got {m:g}"
            )
        if self.emg_input not in ("auto", "raw", "envelope"):
            raise ConfigError(
                f"{self._n('emg_input')} must be auto, raw or envelope, got {self.emg_input!r}"
            )
        if self.angle_units not in ("auto", "deg", "rad"):
            raise ConfigError(
                f"{self._n('angle_units')} must be auto, deg or rad, got {self.angle_units!r}"
            )
        if self.sources is None and not (self.emg_stream and self.angle_stream):
            raise ConfigError("a session needs emg_stream and angle_stream (or sources)")
        if isinstance(self.subject, str | PathLike) and not Path(self.subject).is_file():
            raise ConfigError(f"{self.subject}: subject file not found")
        exo = self.condition
        if exo not in EXO_CONDITIONS:
            raise ConfigError(
                f"{self._n('exo_condition')} must be assisted or non-assisted, got {exo!r}"
            )

    @property
    def condition(self) -> str:
        """The recording's exo condition (from the support ratio unless given)."""
        return self.exo_condition or ("assisted" if self.support_ratio > 0 else "non-assisted")

    # -------------------------------------------------------------- building
    def open(self) -> Session:
        """Check the settings, build the stages (compiling their kernels), open the streams,
        the outlets and the recording, and make the loop. Returns ``self``."""
        if self.loop is not None:
            return self
        self.check()
        if self.record is not None:
            RecordingWriter.check_new(self.record)  # now, not after the model is compiled
        self._effective_safety()
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def _effective_safety(self) -> None:
        safety, file = self.safety, None
        if isinstance(safety, SafetyConfig):
            base = safety
            file = "the given safety settings" if safety.model_fields_set else None
        elif safety is not None:
            file = str(safety)
            base = load_safety_config(safety)
        else:
            base = SafetyConfig()
        self.safety_config, self.safety_sources = effective_safety_config(
            base,
            file=file,
            limit_nm=self.limit_nm,
            rate_limit_nm_s=self.rate_limit_nm_s,
            option_names=(self._n("limit_nm"), self._n("rate_limit_nm_s")),
        )
        for key, src in self.safety_sources.items():
            if src.overruled:
                log.warning("%s = %g from %s (%s)", key, src.value, src.source, src.overruled)

    @property
    def safety_report(self) -> dict[str, dict[str, Any]]:
        """Where each limit came from (``safety`` in ``nmbc run --json``)."""
        out: dict[str, dict[str, Any]] = {}
        for key, v in self.safety_sources.items():
            out[key] = {"value": v.value, "from": v.source}
            if v.overruled:
                out[key]["note"] = v.overruled
        return out

    def _subject(self) -> Any:
        if isinstance(self.subject, str | PathLike):
            return stages.load_subject(self.subject)
        return self.subject

    def _build(self) -> None:
        safety = self.safety_config
        assert safety is not None
        period = 1.0 / self.rate_hz
        # The stages first: without them there is nothing to run. A valid subject, then the
        # streams are found while the model loads (_open_sources takes results or errors).
        subj = self._subject()
        self._resolving = {k: lsl.BackgroundResolve(**a) for k, a in self._stream_args().items()}
        aux_inputs = self.aux_inputs
        if self.online is not None:
            model, self.calibrator, aux = online_mod.build_online_calibration(
                subj, **self._online_args(safety), assist=self.assist
            )
            self._opened.append(self.calibrator)
            aux_inputs = (*aux_inputs, aux)
        elif self.model is not None:
            model = self.model
        else:
            model = stages.build_model(subj)
        # An ensemble's model also publishes its band's bounds; only the plain DOFs are assisted.
        model_dofs = tuple(getattr(model, "base_dof_names", model.dof_names))
        dofs = self.assist or tuple(d for d in model_dofs if d.startswith("ankle_angle"))
        if not dofs:
            raise ConfigError(
                f"no ankle among the model's degrees of freedom ({', '.join(model_dofs)}); "
                f"name the assisted ones with {self._n('assist')}"
            )
        missing = [d for d in dofs if d not in model_dofs]
        if missing:
            raise ConfigError(
                f"{self._n('assist')}: {', '.join(missing)} not among the model's degrees of "
                "freedom"
            )
        self.dofs = dofs
        assistance = self.assistance or stages.build_assistance(
            dofs,
            support_ratio=self.support_ratio,
            limit=safety.limit_nm,
            rate_limit=safety.rate_limit_nm_s,
            period=period,
            max_input_age=safety.watchdog_s,
        )
        if isinstance(model, stages.EnsembleTorqueModel) and self.band_strictness > 0:
            from nmbc.control.band_rule import BandRule

            rule = BandRule(strictness=self.band_strictness, release_s=self.band_release_s)
            assistance = stages.BandAwareAssistance(assistance, model, rule, period)
            log.info(
                "ensemble of %d: band-aware assistance (strictness %g, release %g s); the "
                "Python command path steps every member",
                model.n_members, self.band_strictness, self.band_release_s,
            )  # fmt: skip
        if self.calibrator is not None:
            assistance = online_mod.TransparentAssistance(assistance, model, self.calibrator)
        act = self.actuator
        if act is None and self.simulate_actuator:
            act = actuator_mod.build_actuator(
                dofs, period=period, config=self.actuator_config, design=self.controller_design
            )
        emg, angles = self._open_sources(model, dofs if act is not None else ())
        kind = self._emg_kind(emg)
        stage = self.emg_stage or stages.build_emg_stage(
            subj, emg.channel_names, emg.nominal_rate, kind
        )
        sinks = self._open_sinks(model.dof_names, dofs, act is not None)
        recorder = self._open_recorder(subj, kind)
        clock = self.clock or MonotonicClock()
        command_path = self.command_path
        if command_path == "auto":
            compilable = (
                platform.machine().lower() in ("x86_64", "amd64")
                and isinstance(clock, MonotonicClock)
                and hasattr(assistance, "compiled_parts")
                and (act is None or hasattr(act, "compiled_parts"))
            )
            command_path = "compiled" if compilable else "python"
        log.info("command path: %s", command_path)
        config = LoopConfig(
            rate_hz=self.rate_hz,
            model_rate_hz=self.model_rate_hz,
            command_path=command_path,
            **self.loop_options,
        )
        self.loop = RealtimeLoop(
            emg_source=emg,
            angle_source=angles,
            emg_stage=stage,
            model=model,
            assistance=assistance,
            clock=clock,
            config=config,
            safety=safety,
            actuator=act,
            recorder=recorder,
            aux_inputs=aux_inputs,
            **sinks,
        )
        if self.calibrator is not None:
            model.on_swap = self.loop.safety.forget_estimate

    def _online_args(self, safety: Any) -> dict[str, Any]:
        args = dict(self.online or {})
        if args.get("torque_source") is None:
            name = args.pop("torque_stream", None)
            if not name:
                raise ConfigError(f"{self._n('calibrate_online')} needs {self._n('torque_stream')}")
            args["torque_source"] = lsl.open_source(
                str(name), stream_type="Torque", timeout=self.resolve_timeout
            )
            self._opened.append(args["torque_source"])
        args.pop("torque_stream", None)
        args.setdefault("jump_limit_nm", safety.estimate_jump_nm)
        return args

    def _stream_args(self) -> dict[str, dict[str, Any]]:
        """``resolve_stream``'s arguments for the EMG and the angle stream (none if given)."""
        if self.sources is not None:
            return {}
        t, n = self.resolve_timeout, self._n
        return {
            "emg": dict(name=str(self.emg_stream), stream_type="EMG", timeout=t,
                        source_id=self.emg_source_id, source_id_option=n("emg_source_id")),
            "angles": dict(name=str(self.angle_stream), stream_type=self.angle_type or None,
                           timeout=t, source_id=self.angle_source_id,
                           source_id_option=n("angle_source_id")),
        }  # fmt: skip

    def _open_sources(self, model: Any, act_dofs: tuple[str, ...]) -> tuple[Any, Any]:
        if self.sources is not None:
            return self.sources
        args, resolving = self._stream_args(), self._resolving  # (started by _build)
        log.info("resolving the EMG stream %s", self.emg_stream)
        emg = lsl.open_source(**args["emg"], channel_names=model.channel_names, kind="emg",
                              mapping=self.emg_map, info=resolving["emg"].result)  # fmt: skip
        self._opened.append(emg)
        coords = tuple(dict.fromkeys([*model.coordinate_names, *act_dofs]))
        units = None if self.angle_units == "auto" else self.angle_units
        angles = lsl.open_source(**args["angles"], channel_names=coords, mapping=self.angle_map,
                                 kind="angles", angle_units=units,
                                 info=resolving["angles"].result)  # fmt: skip
        self._opened.append(angles)
        return emg, angles

    def _emg_kind(self, emg: Any) -> str:
        kind = self.emg_input
        if kind == "auto":
            description = getattr(emg, "description", None)
            tag = getattr(description, "extra", {}).get("processing")
            kind = tag if tag in ("raw", "envelope") else "raw"
            if tag not in ("raw", "envelope") and not emg.nominal_rate >= 500.0:
                raise ConfigError(
                    f"EMG stream '{emg.name}' ({emg.nominal_rate:g} Hz) does not say whether "
                    "it carries raw EMG or envelopes (no desc/nmbc/processing), and raw EMG "
                    f"needs at least 500 Hz: pass {self._n('emg_input')} envelope if it "
                    "carries envelopes"
                )
        self.emg_input_kind = kind
        return kind

    def _open_sinks(
        self, model_dofs: Sequence[str], dofs: tuple[str, ...], actuator: bool
    ) -> dict[str, Any]:
        given = dict(self.sinks or {})
        unknown = set(given) - {"torque_biological", "command", "actuator"}
        if unknown:
            raise ConfigError(f"sinks: unknown output(s) {', '.join(sorted(unknown))}")
        prefix = self.outlet_prefix
        specs = (
            ("biological_sink", "torque_biological", model_dofs, 0.0),
            ("command_sink", "command", dofs, self.rate_hz),
            ("actuator_sink", "actuator", dofs, self.rate_hz),
        )
        out: dict[str, Any] = {}
        for arg, key, names, rate in specs:
            if key == "actuator" and not actuator:
                continue
            if key in given:
                out[arg] = given[key]
            elif self.outlets:
                out[arg] = lsl.open_sink(f"{prefix}_{key}", names, nominal_rate=rate)
                self._opened.append(out[arg])
        return out

    def _open_recorder(self, subj: Any, kind: str) -> RecordingWriter | None:
        if self.record is None:
            return None
        if isinstance(self.subject, str | PathLike):
            path = str(Path(self.subject).resolve())
            stem = Path(self.subject).stem
        else:
            path, stem = str(getattr(self.subject, "path", "") or ""), ""
        recorder = RecordingWriter(
            self.record,
            {
                "subject": path,
                "subject_name": str(getattr(subj, "name", "") or stem),
                "name": self.name or self.record.name,
                "support_ratio": self.support_ratio,
                "exo_condition": self.condition,
                "emg_stream": self.emg_stream,
                "angle_stream": self.angle_stream,
                "emg_input": kind,
                "rate_hz": self.rate_hz,
                "model_rate_hz": self.model_rate_hz,
                "safety": self.safety_config.model_dump() if self.safety_config else {},
                "safety_from": self.safety_report,
                "argv": sys.argv,
                **self.session_info,
            },
        )
        self._opened.append(recorder)
        return recorder

    # ---------------------------------------------------------------- running
    def run(self, duration: float | None = None) -> LoopReport:
        """Run until ``duration`` s have passed (``None``: until a stop is requested or a
        SIGINT/SIGTERM), ramp the command to zero, close, and return the report (with the
        priority the loop ran at and where each safety limit came from)."""
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            raise ConfigError(
                f"{self._n('duration')} must be a positive number of seconds, got {duration:g}"
            )
        loop = self.open().loop
        assert loop is not None
        with realtime_priority(self.realtime, cpu=self.cpu) as granted:
            for done in granted:
                log.info("loop thread: %s", done)
            report = loop.run(duration)
        self._opened.clear()  # the loop closed them
        if self.calibrator is not None:
            report.extra["online_calibration"] = online_mod.finish(
                self.calibrator, loop.model, self.record
            )
        report.extra["priority"] = ", ".join(granted) or "normal"
        report.extra["safety"] = self.safety_report
        return report

    def request_stop(self, reason: str = "request") -> None:
        """Ramp the command to zero and end the run (from any thread or a signal handler)."""
        if self.loop is not None:
            self.loop.request_stop(reason)

    def request_reset(self) -> None:
        """Ask for a fault reset (refused while its cause is present)."""
        if self.loop is not None:
            self.loop.request_reset()

    def close(self) -> None:
        """Release what :meth:`open` opened if the session did not run (after :meth:`run`
        the loop has closed everything)."""
        while self._opened:
            obj = self._opened.pop()
            try:
                obj.close()
            except Exception:  # pragma: no cover - must not hide the first error
                log.exception("closing %s failed", getattr(obj, "name", obj))

    def __enter__(self) -> Session:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()
