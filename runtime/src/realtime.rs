//! Real-time setup for a thread: SCHED_FIFO, CPU pinning, locked memory.
//!
//! Each request that the OS refuses (no privilege, no such CPU) is logged once
//! as a warning and the thread runs on without it: a lab laptop without root
//! still gets a working, if less deterministic, pipeline.

use hybrot_config::Realtime;

/// What was actually granted, for the logs and the health report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Granted {
    pub fifo_priority: Option<u8>,
    pub cpu: Option<usize>,
    pub memory_locked: bool,
}

/// Applies `settings` to the calling thread (and, for mlockall, the process).
pub fn apply_to_current_thread(settings: &Realtime, what: &str) -> Granted {
    let mut granted = Granted::default();
    if let Some(cpu) = settings.cpu {
        granted.cpu = pin_current_thread(cpu, what);
    }
    if settings.lock_memory {
        granted.memory_locked = lock_memory(what);
    }
    if let Some(priority) = settings.fifo_priority {
        granted.fifo_priority = set_fifo(priority, what);
    }
    granted
}

/// Pins the calling thread to one CPU. The CPU is checked against the CPUs
/// online, not against the thread's current mask: a thread spawned by a
/// pinned thread inherits a one-CPU mask and must still be able to move.
pub fn pin_current_thread(cpu: usize, what: &str) -> Option<usize> {
    // SAFETY: sysconf only reads a system constant.
    let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    if online > 0 && cpu >= online as usize {
        tracing::warn!("{what}: CPU {cpu} does not exist here ({online} online); running unpinned");
        return None;
    }
    if core_affinity::set_for_current(core_affinity::CoreId { id: cpu }) {
        Some(cpu)
    } else {
        tracing::warn!("{what}: could not pin to CPU {cpu}; running unpinned");
        None
    }
}

/// Moves the calling thread off the hot path: allowed on every online CPU (a
/// thread spawned by a pinned stage inherits its one-CPU mask) and niced to
/// `nice`, so seconds of background work (the classify stage's live training)
/// take the CPU the pinned stages leave. Failures are logged, not fatal: the
/// work still gets done, only less politely. A thread spawned by a stage under
/// SCHED_FIFO inherits that too (and a nice value means nothing to it), so it
/// goes back to normal scheduling first.
pub fn background_current_thread(nice: i32, what: &str) {
    normal_scheduling(what);
    // SAFETY: sysconf only reads a system constant.
    let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }.max(1) as usize;
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET writes inside it for
    // CPUs below CPU_SETSIZE; sched_setaffinity(0) targets the calling thread.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for cpu in 0..online.min(libc::CPU_SETSIZE as usize) {
            libc::CPU_SET(cpu, &mut set);
        }
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc != 0 {
        tracing::warn!(
            "{what}: could not unpin ({}); it shares the stage's CPU",
            std::io::Error::last_os_error()
        );
    }
    // SAFETY: gettid takes no arguments; setpriority on a thread id changes only
    // that thread's nice value on Linux.
    let rc = unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, nice)
    };
    if rc != 0 {
        tracing::warn!(
            "{what}: could not lower its priority ({})",
            std::io::Error::last_os_error()
        );
    }
}

/// Back to SCHED_OTHER if the thread is under a real-time policy.
fn normal_scheduling(what: &str) {
    // SAFETY: sched_getscheduler(0) reads the calling thread's policy.
    let policy = unsafe { libc::sched_getscheduler(0) };
    if policy != libc::SCHED_FIFO && policy != libc::SCHED_RR {
        return;
    }
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: the pointer is to a live sched_param; pid 0 is the calling thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
    if rc != 0 {
        tracing::warn!(
            "{what}: could not leave real-time scheduling ({}); it competes with the stage",
            std::io::Error::last_os_error()
        );
    }
}

fn lock_memory(what: &str) -> bool {
    // SAFETY: mlockall takes flags only; failure is reported through the return value.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        true
    } else {
        let err = std::io::Error::last_os_error();
        tracing::warn!("{what}: mlockall refused ({err}); pages may fault in on the hot path");
        false
    }
}

/// Puts the calling thread under SCHED_FIFO at `priority`; warns and returns
/// `None` where refused.
pub fn set_fifo(priority: u8, what: &str) -> Option<u8> {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    };
    let value = match ThreadPriorityValue::try_from(priority) {
        Ok(v) => v,
        Err(e) => {
            tracing::warn!(
                "{what}: priority {priority} not accepted ({e}); running at normal priority"
            );
            return None;
        }
    };
    let result = thread_priority::set_thread_priority_and_policy(
        thread_priority::thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    );
    match result {
        Ok(()) => Some(priority),
        Err(e) => {
            tracing::warn!(
                "{what}: SCHED_FIFO {priority} refused ({e:?}); running at normal priority"
            );
            None
        }
    }
}

#[cfg(test)]
#[allow(clippy::expect_used)]
mod tests {
    use super::*;

    fn policy() -> i32 {
        // SAFETY: reads the calling thread's policy.
        unsafe { libc::sched_getscheduler(0) }
    }

    /// A thread a SCHED_FIFO stage spawns inherits the policy; a background
    /// thread must not keep it, or seconds of its work would preempt the
    /// whole pinned chain.
    #[test]
    fn a_background_thread_leaves_real_time_scheduling() {
        let (granted, after) = std::thread::spawn(|| {
            let granted = set_fifo(10, "test");
            background_current_thread(10, "test");
            (granted, policy())
        })
        .join()
        .expect("thread");
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } == 0 {
            assert_eq!(granted, Some(10), "root is granted SCHED_FIFO");
        }
        assert_eq!(after, libc::SCHED_OTHER);
    }
}
