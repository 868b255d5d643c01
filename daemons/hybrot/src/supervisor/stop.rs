//! Stopping a pipeline in data-flow order ([`plan::stop_order`]), each stage
//! given [`STOP_TIMEOUT`] to exit after SIGTERM before it is killed.

use std::time::{Duration, Instant};

use hybrot_ipc_schema::Stage;
use hybrot_runtime::plan;

use super::Pipeline;

/// How long a stage may take to exit after SIGTERM before it is killed.
const STOP_TIMEOUT: Duration = Duration::from_secs(5);

impl Pipeline {
    /// Stops the stages in the order they were started after acquisition:
    /// the source first (so nothing new enters), the recorder last (so it
    /// sees what the others sent). Returns the stages that failed.
    pub fn stop(&mut self) -> Vec<String> {
        let started: Vec<Stage> = self.running.iter().map(|r| r.stage).collect();
        let order = plan::stop_order(&started);
        let mut failures = Vec::new();
        for (n, i) in order.into_iter().enumerate() {
            let r = &mut self.running[i];
            let Some(child) = r.child.as_mut() else {
                continue;
            };
            if let Ok(Some(status)) = child.try_wait() {
                if !status.success() {
                    failures.push(format!("hybrot-{} {status}", r.stage.name()));
                }
                continue;
            }
            // SAFETY: kill() only sends a signal to our own child's pid.
            unsafe {
                libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
            }
            let deadline = Instant::now() + STOP_TIMEOUT;
            let status = loop {
                match child.try_wait() {
                    Ok(Some(status)) => break Some(status),
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(2))
                    }
                    _ => {
                        let _ = child.kill();
                        break child.wait().ok();
                    }
                }
            };
            match status {
                Some(s) if s.success() => {}
                Some(s) => failures.push(format!("hybrot-{} {s}", r.stage.name())),
                None => failures.push(format!("hybrot-{} could not be reaped", r.stage.name())),
            }
            if n == 0 {
                // Let the samples already in flight reach the end of the chain.
                std::thread::sleep(Duration::from_millis(200));
            }
        }
        self.running.clear();
        hybrot_cards::cleanup(&self.prefix);
        failures
    }
}
