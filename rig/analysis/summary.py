"""The end-of-run summary a user reads: tracking error (the paper's measure) and loop timing."""
from __future__ import annotations

from rig.config.load import RigConfig
from rig.control.loop import RunResult
from rig.analysis.stats import steady_state, timing_stats, sync_period_jitter
from rig.control.tuning import summary_lines as tuning_lines


def format_summary(result: RunResult, cfg: RigConfig) -> str:
    c = cfg.control
    rec = result.records
    n = rec.n
    lines = [f"rig run: sensing {result.scheme}, clock {result.clock}, {n} ticks "
             f"({n * result.period:.3f} s of {c.loop.duration:.3f} s) in {result.wall_time:.2f} s wall — "
             f"{result.reason}"]
    ss = steady_state(rec, c.loop.settle_time, c.trajectory.frequency, result.period, c.trajectory.amplitude)
    window = ss.window
    if window.stop > window.start:
        t = rec["t"]
        lines.append(f"steady state: last {ss.cycles:.0f} whole reference cycles, "
                     f"t = {t[window.start]:.3f}–{t[window.stop - 1] + result.period:.3f} s "
                     f"(after settle_time {c.loop.settle_time:g} s)")
        amp = c.trajectory.amplitude
        for label, s in (("encoder θ", ss.encoder), ("true θ   ", ss.true)):
            if s is not None:
                lines.append(f"  tracking error vs {label}: peak-to-peak {s.pp_percent:.4f} % of "
                             f"{2 * amp:g} rad, RMS {s.rms:.3e} rad")
    else:
        lines.append(f"steady state: none (run shorter than settle_time {c.loop.settle_time:g} s "
                     f"+ one reference period)")
    ts = timing_stats(rec["lateness"], rec["latency"])
    cnt = result.counters
    if ts is not None and result.clock == "real":
        lines.append(f"timing: period jitter p50 {ts.lateness_p50_us:.1f} µs, p99 {ts.lateness_p99_us:.1f} µs, "
                     f"max {ts.lateness_max_us:.1f} µs | SYNC→command p50 {ts.latency_p50_us:.1f} µs, "
                     f"p99 {ts.latency_p99_us:.1f} µs, max {ts.latency_max_us:.1f} µs")
        sj = sync_period_jitter(result.sync_stamps, result.period) if result.sync_stamps is not None else None
        if sj is not None:
            lines.append(f"kernel SYNC on the bus (receive timestamps): period {sj.mean_us:.1f} µs mean, "
                         f"|period − T| p50 {sj.p50_us:.1f} µs, p99 {sj.p99_us:.1f} µs, max {sj.max_us:.1f} µs "
                         f"over {sj.periods} periods")
        if result.realtime:
            lines.append(f"real-time aids: {result.realtime}")
    elif ts is not None:
        lines.append(f"timing: lockstep (no deadlines); SYNC→command wall p50 {ts.latency_p50_us:.1f} µs, "
                     f"p99 {ts.latency_p99_us:.1f} µs")
    overrun = f" (largest {cnt.max_overrun * 1e6:.0f} µs late)" if cnt.missed_deadlines else ""
    lines.append(f"missed deadlines {cnt.missed_deadlines}{overrun} | frames lost {cnt.missed_samples} "
                 f"(stale {cnt.stale_samples}) | malformed {cnt.malformed_frames}{_kinds(cnt.malformed_by_frame)} "
                 f"| unknown {cnt.unknown_frames}{_kinds(cnt.unknown_by_kind)} "
                 f"| voltage clamped {cnt.voltage_clamped} ticks")
    if cnt.error_frames:
        kinds = ", ".join(f"{kind} {n}" for kind, n in sorted(cnt.can_errors.items(), key=lambda kv: -kv[1]))
        lines.append(f"CAN error frames {cnt.error_frames}: {kinds}")
        last = next((data.get("text") for _, kind, data in reversed(result.events) if kind == "can_error"), None)
        if last:
            lines.append(f"  last: {last}")
    lines += tuning_lines(result.events)
    for text in (result.hardware or {}).get("defaults", ()):
        lines.append(f"bring-up default (by the standard): {text}")
    for text in (result.hardware or {}).get("bring_up", ()):
        lines.append(f"bring-up: {text}")
    code_sequence = (result.hardware or {}).get("code_sequence")
    if code_sequence:
        lines.append(f"bring-up: encoder {code_sequence} (reported, not applied: the angle's sign is "
                     f"rig.yaml encoder.direction {result.hardware.get('encoder_direction', 1)})")
    dc = result.direction_check
    if dc is not None and dc.get("outcome") == "expected":
        lines.append(f"{dc['reason']}; {dc['ticks']} ticks before the loop's first")
    if result.shutdown:
        lines.append(f"shutdown: {result.shutdown}")
    return "\n".join(lines)


def _kinds(counts: dict[str, int]) -> str:
    """' (encoder_position 3, amplifier_status 1)' — the per-kind split of a bad-frame count."""
    if not counts:
        return ""
    return " (" + ", ".join(f"{k} {n}" for k, n in sorted(counts.items(), key=lambda kv: -kv[1])) + ")"
