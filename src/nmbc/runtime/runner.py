"""Running a :class:`~nmbc.runtime.loop.RealtimeLoop`: the Python path's ticks on the
:class:`~nmbc.runtime.schedule.TickSchedule`, and the start and the end both paths share.

The start (:func:`start_inputs`, :func:`arm_when_ready`): the backlog that arrived before the
run is dropped and the watchdog armed once every input has sent a sample. The end
(:func:`finish`, :func:`close`): the report, the stop recorded, zeros published for
``linger_s`` before the outlets close. :func:`run_python` is the Python path's run; the compiled
path's is :class:`~nmbc.runtime.compiled.CompiledCommandPath`.
"""

from __future__ import annotations

import gc
import logging
import math
from typing import TYPE_CHECKING, Any

from nmbc.runtime.report import LoopReport, LoopStatus
from nmbc.runtime.schedule import TickSchedule

if TYPE_CHECKING:
    from nmbc.runtime.loop import RealtimeLoop

__all__ = ["arm_when_ready", "close", "finish", "run_python", "start_inputs", "status_now"]

log = logging.getLogger("nmbc.runtime.loop")  # the loop's messages, wherever they are made


def run_python(loop: RealtimeLoop, duration: float | None, close_at_end: bool) -> LoopReport:
    """:meth:`RealtimeLoop.run` on the Python path: every tick in this thread."""
    clock, cfg, period = loop.clock, loop.config, loop.period
    prepare = getattr(clock, "prepare", None)
    if callable(prepare):
        prepare()
    ramp_limit = loop.safety_config.limit_nm / loop.safety_config.rate_limit_nm_s + 0.1
    stop_time: float | None = None
    ramp_down = 0.0
    discarded = start_inputs(loop)
    try:
        with loop.running():
            start = clock.now()
            sched = loop.schedule = TickSchedule(period, start)
            if loop.recorder is not None:
                loop.recorder.event("start", start, rate_hz=cfg.rate_hz)
            armed = False
            next_status = start
            next_gc = start + 1.0
            warm = min(cfg.warm_up_s, 0.5 * period)
            recorder = loop.recorder
            next_kick = start
            spin_until = getattr(clock, "spin_until", clock.sleep_until)
            while True:
                t_next = sched.deadline
                if warm > 0.0:
                    # Wake early, warm the tick's code up, then spin (a sleep would let the
                    # caches go cold again).
                    clock.sleep_until(t_next - warm)
                    if t_next - clock.now() > 0.25 * warm:
                        loop.warm.run()
                    spin_until(t_next)
                else:
                    clock.sleep_until(t_next)
                t_wake = clock.now()
                loop.wake_stats.add(t_wake - t_next)
                if not armed:
                    armed = arm_when_ready(loop, t_wake, start)
                if duration is not None and t_wake - start >= duration:
                    loop.request_stop("duration")
                if loop.stop_reason is not None and stop_time is None:
                    stop_time = t_wake
                    log.info("stopping (%s): ramping the command to zero", loop.stop_reason)
                loop.tick(t_wake)
                t_done = clock.now()
                loop.tick_stats.add(t_done - t_wake)
                sched.done(t_done)
                if recorder is not None and t_done >= next_kick:
                    # The writer gathers records (with the GIL) now, while this thread sleeps,
                    # not in the middle of a tick.
                    recorder.kick()
                    next_kick = t_done + recorder.flush_interval
                if stop_time is not None and (
                    loop.guard.at_zero or t_done - stop_time > ramp_limit
                ):
                    ramp_down = t_done - stop_time
                    break
                if t_done >= next_status:
                    loop.status = status_now(loop, t_done, start)
                    next_status = t_done + cfg.status_interval_s
                elif cfg.gc_freeze and t_done >= next_gc and sched.deadline - t_done > 0.5 * period:
                    gc.collect(0)  # young objects only, in idle time
                    next_gc = t_done + 1.0
            end = clock.now()
            loop.status = status_now(loop, end, start)
    except BaseException:
        if close_at_end:
            close(loop)
            if loop.recorder is not None:
                loop.recorder.close()
        raise
    if close_at_end:
        close(loop)
    extra: dict[str, Any] = {}
    if cfg.model_cpu_time:
        extra["model_compute_cpu"] = loop.model_cpu_stats.summary().to_dict(1e6, "us")
    return finish(loop, start, end, ramp_down, discarded, extra, close_at_end=close_at_end)


def status_now(loop: RealtimeLoop, now: float, start: float) -> LoopStatus:
    """A snapshot for a live display."""
    elapsed = now - start
    lat = loop.latency_stats
    faults = loop.safety.faults
    last = faults[-1] if faults else None
    return LoopStatus(
        elapsed_s=elapsed,
        ticks=loop.ticks,
        rate_hz=loop.ticks / elapsed if elapsed > 0 else math.nan,
        missed=loop.missed,
        missed_fraction=loop.schedule.missed_fraction,
        latency_p50_ms=lat.percentile(50) * 1e3,
        latency_p99_ms=lat.percentile(99) * 1e3,
        model_p99_us=loop.model_stats.percentile(99) * 1e6,
        model_updates=loop.model_updates,
        tripped=loop.safety.tripped,
        n_faults=len(faults),
        last_fault="" if last is None else f"{last.cause}: {last.detail}",
        command=tuple(float(c) for c in loop.guard.command),
        biological=tuple(float(b) for b in loop.biological),
        stopping=loop.stop_reason is not None,
    )


def finish(
    loop: RealtimeLoop,
    start: float,
    end: float,
    ramp_down: float,
    discarded: int,
    extra: dict[str, Any],
    *,
    close_at_end: bool,
) -> LoopReport:
    """The run's report, with the stop recorded (and the recording closed with it)."""
    cfg = loop.config
    elapsed = max(end - start, 1e-12)
    mode = (
        "each joint-angle frame" if cfg.model_rate_hz is None else f"fixed {cfg.model_rate_hz:g} Hz"
    )
    report = LoopReport(
        duration_s=elapsed,
        ticks=loop.ticks,
        rate_hz=loop.ticks / elapsed,
        target_rate_hz=cfg.rate_hz,
        missed_deadlines=loop.missed,
        missed_fraction=loop.schedule.missed_fraction,
        skipped_ticks=loop.skipped,
        tick=loop.tick_stats.summary(),
        model=loop.model_stats.summary(),
        latency=loop.latency_stats.summary(),
        wake_late=loop.wake_stats.summary(),
        model_updates=loop.model_updates,
        model_rate_hz=loop.model_updates / elapsed,
        model_mode=mode,
        samples=loop.safety.stream_counts(),
        faults=tuple(loop.safety.faults),
        tripped_at_end=loop.safety.tripped,
        stopped_by=loop.stop_reason or "end",
        ramp_down_s=ramp_down,
        resets=loop.resets,
        stale_emg_frames=loop.stale_emg_frames,
        discarded_at_start=discarded,
        extra=extra,
    )
    if loop.recorder is not None:
        loop.recorder.event("stop", end, reason=report.stopped_by)
        if close_at_end:
            loop.recorder.close(summary=report.to_dict())
    return report


def arm_when_ready(loop: RealtimeLoop, now: float, start: float) -> bool:
    """Start the watchdog once every input has sent a sample (or after ``startup_timeout_s``);
    returns whether it is armed."""
    counts = loop.safety.stream_counts()
    if all(c["samples"] > 0 for c in counts.values()) or (
        now - start >= loop.config.startup_timeout_s
    ):
        loop.safety.arm(now)
        return True
    return False


def start_inputs(loop: RealtimeLoop) -> int:
    """Drop the backlog (``discard_backlog``) and restart the watchdog; returns the count."""
    discarded = 0
    if loop.config.discard_backlog:
        for src in (loop.emg_source, loop.angle_source, *(a.source for a in loop.aux_inputs)):
            for _ in range(10000):
                _, ts = src.pull()
                if ts.shape[0] == 0:
                    break
                discarded += int(ts.shape[0])
        # Frames already queued by ticks before the run, and an estimate made from them, are as
        # old as the dropped samples: estimated now, they would be refused as stale.
        discarded += loop.frames.drop_waiting()
        loop.forget_estimate()
        if discarded:
            log.info("dropped %d samples that arrived before the loop started", discarded)
    # The gap left by dropped samples is not a loss in the streams; the watchdog counts from now.
    loop.safety.restart(loop.clock.now(), forget_time_stamps=discarded > 0)
    return discarded


def _linger(loop: RealtimeLoop) -> None:
    """Keep publishing the command, ramping on to zero, then zeros, for ``linger_s`` (and until
    it is zero) before the outlets close.

    liblsl sends samples from a queue of its own: an outlet destroyed right after its last push
    drops what is still queued, and subscribers were left with the ramp's last values (−16, −23,
    −3.9 N·m) instead of zero. liblsl cannot say when its queue is empty; a subscriber that is
    connected receives the zeros within milliseconds, and 200 ms of them leave it far more than
    that. The samples are recorded as they are published.
    """
    sink = loop.command_sink
    if sink is None:
        return
    clock = loop.clock
    t_next = clock.now()
    end = t_next + loop.config.linger_s
    # The guard reaches zero within limit / rate_limit (100 s at worst): wait no longer.
    give_up = end + loop.safety_config.limit_nm / loop.safety_config.rate_limit_nm_s
    rec = loop.recorded.get("command")
    zero = loop.zero_target
    while True:
        cmd = loop.guard.step(zero, zero=True)
        t_pub = clock.now()
        try:
            sink.push(cmd, t_pub)
        except Exception:  # a broken outlet must not hide the report
            log.exception("publishing the final zero command failed")
            return
        if rec is not None:
            rec.append(t_pub, t_pub, cmd)
        if (t_pub >= end and loop.guard.at_zero) or t_pub >= give_up:
            return
        t_next += loop.period
        clock.sleep_until(t_next)


def close(loop: RealtimeLoop) -> None:
    """Publish zeros for ``linger_s`` (see :func:`_linger`), then release every source and sink
    (errors here are logged: they must not hide the report)."""
    _linger(loop)
    for obj in (
        loop.command_sink,
        loop.biological_sink,
        loop.actuator_sink,
        loop.emg_source,
        loop.angle_source,
        *(a.source for a in loop.aux_inputs),
    ):
        if obj is not None:
            try:
                obj.close()
            except Exception:  # pragma: no cover
                log.exception("closing %s failed", getattr(obj, "name", obj))
