//! The supervision loop: health read, dead and hung stages handled, a status
//! line once a second, until the run's end.

use std::time::{Duration, Instant};

use hybrot_runtime::signals;

use super::Pipeline;

/// Runs a started pipeline until `duration` passes, Ctrl-C, or a stage dies
/// and is not restarted (restarts off, or too many),
/// printing a one-line status on stderr every second.
pub fn supervise(
    pipeline: &mut Pipeline,
    duration: Option<Duration>,
    status: impl Fn(&Pipeline, f64) -> String,
) -> anyhow::Result<Option<String>> {
    let started = Instant::now();
    let mut next_status = started;
    // On a terminal the status line is redrawn in place (indicatif); otherwise
    // (a log file, a test) one plain line per second.
    let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let line = tty.then(|| {
        let bar = indicatif::ProgressBar::with_draw_target(
            None,
            indicatif::ProgressDrawTarget::stderr_with_hz(4),
        );
        bar.set_style(
            indicatif::ProgressStyle::with_template("{msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
        );
        bar
    });
    let mut problem = None;
    loop {
        if signals::termination_requested() {
            break;
        }
        if duration.is_some_and(|d| started.elapsed() >= d) {
            break;
        }
        pipeline.poll_health()?;
        if let Err(why) = pipeline.watch() {
            problem = Some(why);
            break;
        }
        if pipeline.source_done() {
            break;
        }
        if Instant::now() >= next_status {
            let text = status(pipeline, started.elapsed().as_secs_f64());
            match &line {
                Some(bar) => bar.set_message(text),
                None => eprintln!("{text}"),
            }
            // After a stall, one line now rather than one per second missed.
            next_status = (next_status + Duration::from_secs(1)).max(Instant::now());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    if let Some(bar) = line {
        // Leave the last status on screen.
        bar.abandon();
    }
    Ok(problem)
}
