//! The recording's stall baseline (`/run/stalls`): a thread that sleeps 1 ms
//! at a time and, once a second, reports how late it woke.

use hybrot_recording::StallRecord;
use hybrot_runtime::monotonic_ns;

/// Period of the stall probe: it sleeps this long and measures how late it wakes.
const PROBE_PERIOD_NS: u64 = 1_000_000;

/// Starts the stall probe: a thread that sleeps `PROBE_PERIOD_NS` at a time
/// and, once a second, reports how late it woke. On this project's CI VM
/// threads stall for tens of ms now and then; the recording carries that
/// baseline so every tail figure can be read beside it.
pub fn start_stall_probe() -> std::sync::mpsc::Receiver<StallRecord> {
    let (tx, rx) = std::sync::mpsc::channel();
    let spawned = std::thread::Builder::new()
        .name("hybrot-stall-probe".into())
        .spawn(move || {
            hybrot_runtime::clock::tighten_timer_slack();
            loop {
                let start = monotonic_ns();
                let mut next = start;
                let mut r = StallRecord {
                    t_ns: 0,
                    period_ns: PROBE_PERIOD_NS,
                    wakeups: 0,
                    late_over_1ms: 0,
                    late_total_ns: 0,
                    max_late_ns: 0,
                    span_ns: 0,
                };
                while next < start + 1_000_000_000 {
                    next += PROBE_PERIOD_NS;
                    hybrot_runtime::clock::sleep_until(next);
                    let now = monotonic_ns();
                    let late = now.saturating_sub(next);
                    r.wakeups += 1;
                    r.max_late_ns = r.max_late_ns.max(late);
                    if late > 1_000_000 {
                        r.late_over_1ms += 1;
                        r.late_total_ns += late;
                    }
                    // After a stall, start counting again from now rather than
                    // replaying the missed periods.
                    next = next.max(now);
                }
                r.t_ns = monotonic_ns();
                r.span_ns = r.t_ns - start;
                if tx.send(r).is_err() {
                    return;
                }
            }
        });
    if let Err(e) = spawned {
        tracing::warn!("no stall probe ({e}); the recording will lack /run/stalls");
    }
    rx
}
