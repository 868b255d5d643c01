//! The iceoryx2 plumbing: one node per process, every service declared with
//! the same settings by every process, publishers that ring their service's
//! doorbell ([`crate::doorbell`]), subscribers that can be waited on.
//!
//! iceoryx2 requires two processes to declare a service with compatible
//! settings, so every service is opened here and nowhere else.

use std::fmt::Debug;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::doorbell::Doorbell;
use crate::RuntimeError;

/// The environment variable that isolates one pipeline's shared memory from
/// another's (tests run pipelines side by side under distinct prefixes).
pub const PREFIX_ENV: &str = "HYBROT_IPC_PREFIX";
/// Prefix used when [`PREFIX_ENV`] is not set.
pub const DEFAULT_PREFIX: &str = "hybrot_";

/// How deep a service's buffers and history are: high-rate sample streams need
/// room for a recorder that stalls for a few hundred ms, events need little.
///
/// The services the recorder records keep a history as deep as their buffers: a
/// subscriber that joins late (a restarted stage) is handed what was published
/// while it was down, so a recorder restarted within the history loses nothing,
/// and a restarted window or fsm stage resumes on what it missed. The window
/// stage's outputs, which only classify reads, keep none: a history on a
/// high-rate stream costs its publisher and readers CPU (each new message lands
/// in a cold slot; docs/performance.md), and a restarted classifier only loses
/// the labels of its own downtime. Consumers that act on the world (control's
/// events, inject's commands and samples) subscribe with [`Ipc::input_from_now`]
/// instead: a stale command must never reach a neuron.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rate {
    /// The acquired samples: the one stream the recording must hold whole.
    Samples,
    /// Recorded high-rate streams: labels, ground truth, oscillators, joints.
    Recorded,
    /// Unrecorded high-rate streams: normalised samples, windows (no history).
    Stream,
    /// Events, commands, outputs (a few per second).
    Sparse,
    /// Health reports: like [`Rate::Sparse`], but never back-pressured (a slow
    /// reader of health reports must not stall a stage, even in a replay).
    Health,
    /// Values that replace the last one and are sent again every second (the
    /// wake rules for acquisition's on-demand blocks): like [`Rate::Sparse`], but
    /// never back-pressured. They flow against the data (classify → window →
    /// acquisition), so a blocking send there closes a cycle: in a replay at
    /// `max` on two unpinned cores, classify waited for room in window's wake
    /// queue while window, never out of sample blocks, waited for room in
    /// classify's (docs/architecture.md, "Replay").
    Latest,
}

impl Rate {
    /// Buffer depth, in messages.
    pub fn buffer(self) -> usize {
        match self {
            // 4096 blocks: 0.8 s at 10 kHz with sim.toml's publish_every = 2 (0.4 s
            // at 1), the longest a restarted recorder may take to subscribe again
            // without a gap. Twice as deep cost the hot path 6 % of a core (a
            // larger segment cycled through: docs/performance.md).
            Rate::Samples => 4096,
            // >= 0.4 s at 10 kHz.
            Rate::Recorded | Rate::Stream => 4096,
            Rate::Sparse | Rate::Health | Rate::Latest => 256,
        }
    }

    /// History depth, in messages (what a late subscriber is handed).
    pub fn history(self) -> usize {
        match self {
            Rate::Stream => 0,
            r => r.buffer(),
        }
    }
}

/// The prefix of this process's iceoryx2 resources.
pub fn prefix_from_env() -> String {
    std::env::var(PREFIX_ENV).unwrap_or_else(|_| default_prefix(effective_uid()))
}

/// The prefix a stage started by hand uses. `/dev/shm` is shared by every user
/// and iceoryx2 names its segments there by prefix alone, so two users' stages
/// must not share one: root keeps the historical `hybrot_`, others get their uid.
pub fn default_prefix(uid: u32) -> String {
    if uid == 0 {
        DEFAULT_PREFIX.to_string()
    } else {
        format!("hybrot{uid}_")
    }
}

/// A prefix no other run can be using: `hy<pid>_` for root (as before),
/// `hy<uid>-<pid>_` for others, so a file a dead run of another user left under
/// a recycled pid cannot be mistaken for ours.
pub fn unique_prefix(pid: u32) -> String {
    match effective_uid() {
        0 => format!("hy{pid}_"),
        uid => format!("hy{uid}-{pid}_"),
    }
}

/// The environment variable that moves iceoryx2's root directory (its node and
/// service descriptions; shared memory stays in `/dev/shm`).
pub const ROOT_ENV: &str = "HYBROT_IPC_ROOT";
/// iceoryx2's own default root, kept for root.
pub const ROOT_USER_ROOT: &str = "/tmp/iceoryx2";

/// The iceoryx2 root of user `uid` when [`ROOT_ENV`] is not set. iceoryx2 creates
/// its root with mode 0750, so one shared `/tmp/iceoryx2` works only for whoever
/// created it first; each user gets their own. (Not `$XDG_RUNTIME_DIR`: `runuser`,
/// `sudo` and cron do not set it, and `hybrot status` in another shell must
/// arrive at the same directory as the pipeline it looks for.)
pub fn default_root(uid: u32) -> std::path::PathBuf {
    if uid == 0 {
        std::path::PathBuf::from(ROOT_USER_ROOT)
    } else {
        std::path::PathBuf::from(format!("{ROOT_USER_ROOT}-{uid}"))
    }
}

/// The iceoryx2 root of this process: [`ROOT_ENV`] if set, else [`default_root`].
pub fn root_from_env() -> std::path::PathBuf {
    match std::env::var_os(ROOT_ENV) {
        Some(v) if !v.is_empty() => std::path::PathBuf::from(v),
        _ => default_root(effective_uid()),
    }
}

fn effective_uid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// A user's name for messages, or `uid N` when the user database has none.
pub fn user_name(uid: u32) -> String {
    // SAFETY: passwd is plain data (integers and pointers); all-zero is a valid value.
    let mut pwd: libc::passwd = unsafe { std::mem::zeroed() };
    let mut buf = vec![0 as libc::c_char; 4096];
    let mut result: *mut libc::passwd = std::ptr::null_mut();
    // SAFETY: every pointer refers to live storage of the stated size; the name
    // is copied out before `buf` goes away.
    let rc = unsafe { libc::getpwuid_r(uid, &mut pwd, buf.as_mut_ptr(), buf.len(), &mut result) };
    if rc == 0 && !result.is_null() && !pwd.pw_name.is_null() {
        // SAFETY: getpwuid_r succeeded, so pw_name is a NUL-terminated string in `buf`.
        let name = unsafe { std::ffi::CStr::from_ptr(pwd.pw_name) };
        return format!("{} (uid {uid})", name.to_string_lossy());
    }
    format!("uid {uid}")
}

/// The iceoryx2 root (or a directory it needs) that this process cannot write.
#[derive(Debug, thiserror::Error)]
#[error(
    "iceoryx2 root {root}: {dir} is not writable by {me}: it is owned by {owner}, mode {mode}; \
     set HYBROT_IPC_ROOT to a directory of your own (your default is {default}), \
     or have its owner remove {root}"
)]
pub struct RootNotWritable {
    pub dir: String,
    pub owner: String,
    pub mode: String,
    pub me: String,
    pub root: String,
    pub default: String,
}

/// Whether this process may create entries in `dir` (write and search).
fn writable(dir: &std::path::Path) -> bool {
    use std::os::unix::ffi::OsStrExt;
    let Ok(c) = std::ffi::CString::new(dir.as_os_str().as_bytes()) else {
        return false;
    };
    // SAFETY: `c` is a valid NUL-terminated path. AT_EACCESS: judged as the
    // effective uid, the one that will create the files.
    unsafe {
        libc::faccessat(
            libc::AT_FDCWD,
            c.as_ptr(),
            libc::W_OK | libc::X_OK,
            libc::AT_EACCESS,
        ) == 0
    }
}

fn not_writable(dir: &std::path::Path, root: &std::path::Path) -> RuntimeError {
    use std::os::unix::fs::MetadataExt;
    let (owner, mode) = match std::fs::metadata(dir) {
        Ok(m) => (user_name(m.uid()), format!("{:04o}", m.mode() & 0o7777)),
        Err(_) => ("unknown".to_string(), "unknown".to_string()),
    };
    RuntimeError::IpcRoot(Box::new(RootNotWritable {
        dir: dir.display().to_string(),
        owner,
        mode,
        me: user_name(effective_uid()),
        root: root.display().to_string(),
        default: default_root(effective_uid()).display().to_string(),
    }))
}

/// Checks, before iceoryx2 touches it, that `root` (and the `nodes` and
/// `services` directories iceoryx2 keeps in it) can be written by this
/// process, or created: iceoryx2 itself only says `InternalError`.
pub fn check_root(root: &std::path::Path) -> Result<(), RuntimeError> {
    if !root.is_absolute() {
        return Err(RuntimeError::IpcRootPath(root.display().to_string()));
    }
    if root.exists() {
        if !root.is_dir() {
            return Err(RuntimeError::IpcRootPath(root.display().to_string()));
        }
        for dir in [
            root.to_path_buf(),
            root.join("nodes"),
            root.join("services"),
        ] {
            if dir.exists() && !writable(&dir) {
                return Err(not_writable(&dir, root));
            }
        }
        return Ok(());
    }
    // It will be created: the nearest existing ancestor must let us.
    let mut ancestor = root;
    while let Some(parent) = ancestor.parent() {
        ancestor = parent;
        if ancestor.exists() {
            return if ancestor.is_dir() && writable(ancestor) {
                Ok(())
            } else {
                Err(not_writable(ancestor, root))
            };
        }
    }
    Ok(())
}

/// Checks a prefix before it becomes part of file names.
pub fn validate_prefix(prefix: &str) -> Result<(), RuntimeError> {
    let ok = !prefix.is_empty()
        && prefix.len() <= 32
        && prefix
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.');
    if ok {
        Ok(())
    } else {
        Err(RuntimeError::Prefix(prefix.to_string()))
    }
}

/// Removes every file a pipeline under `prefix` left in `/dev/shm` and in this
/// process's iceoryx2 root ([`root_from_env`]; iceoryx2 keeps a management
/// segment per prefix after its last node is gone, a process killed with -9
/// leaves its ports, and a node that failed to start leaves its first segment).
/// Call it only once every process of that pipeline has exited. Returns the
/// number of files removed.
pub fn remove_prefix_resources(prefix: &str) -> usize {
    remove_prefix_resources_in(prefix, &root_from_env())
}

/// [`remove_prefix_resources`] for the iceoryx2 root `root`.
pub fn remove_prefix_resources_in(prefix: &str, root: &std::path::Path) -> usize {
    if validate_prefix(prefix).is_err() {
        return 0;
    }
    let mut removed = remove_matching(std::path::Path::new("/dev/shm"), prefix, false, root);
    removed += remove_matching(root, prefix, true, root);
    removed
}

fn remove_matching(
    dir: &std::path::Path,
    prefix: &str,
    recurse: bool,
    root: &std::path::Path,
) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let path = entry.path();
        let is_dir = entry.file_type().is_ok_and(|t| t.is_dir());
        if is_dir && recurse {
            removed += remove_matching(&path, prefix, true, root);
            // Node directories are named by id, not prefix: drop them once empty.
            if dir != root {
                let _ = std::fs::remove_dir(&path);
            }
        } else if !is_dir
            && entry.file_name().to_string_lossy().starts_with(prefix)
            && std::fs::remove_file(&path).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

/// What a publisher does when a subscriber's buffer is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Live: the oldest message is overwritten (a stalled recorder must never
    /// stall acquisition); the loss shows as a gap in the sample indices.
    Overwrite,
    /// Replay: the publisher waits until the subscriber has room, so nothing
    /// is lost and the pipeline runs at the pace of its slowest stage.
    Block,
}

impl Delivery {
    /// [`Delivery::Block`] in a replay ([`crate::replay::replay_clock`]), else
    /// [`Delivery::Overwrite`]. Every process of a pipeline gets the same
    /// environment, so all declare their services alike.
    pub fn from_env() -> Self {
        if crate::replay::replay_clock().is_some() {
            Delivery::Block
        } else {
            Delivery::Overwrite
        }
    }

    /// The delivery of a service of this rate ([`Rate::Health`] and
    /// [`Rate::Latest`] always overwrite).
    fn of(self, rate: Rate) -> Self {
        if matches!(rate, Rate::Health | Rate::Latest) {
            Delivery::Overwrite
        } else {
            self
        }
    }
}

/// One process's connection to the pipeline.
pub struct Ipc {
    node: Node<ipc::Service>,
    prefix: String,
    delivery: Delivery,
}

impl Debug for Ipc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ipc").field("prefix", &self.prefix).finish()
    }
}

impl Ipc {
    /// Creates the node `name` under `prefix`, in the iceoryx2 root
    /// [`root_from_env`]. Creating a node also removes the resources of dead
    /// nodes (a stage killed with -9), so a restarted stage finds its services clean.
    pub fn open(name: &str, prefix: &str) -> Result<Self, RuntimeError> {
        Self::open_in(name, prefix, &root_from_env())
    }

    /// [`Ipc::open`] in the iceoryx2 root `root`.
    pub fn open_in(name: &str, prefix: &str, root: &std::path::Path) -> Result<Self, RuntimeError> {
        validate_prefix(prefix)?;
        check_root(root)?;
        iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Warn);
        let mut config = Config::default();
        config.global.prefix = FileName::new(prefix.as_bytes())
            .map_err(|e| RuntimeError::Ipc(format!("prefix {prefix:?}: {e:?}")))?;
        {
            use std::os::unix::ffi::OsStrExt;
            let path = Path::new(root.as_os_str().as_bytes())
                .map_err(|_| RuntimeError::IpcRootPath(root.display().to_string()))?;
            config.global.set_root_path(&path);
        }
        let node_name = NodeName::new(name)
            .map_err(|e| RuntimeError::Ipc(format!("node name {name:?}: {e:?}")))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            // Our own handler sets a flag that spinning loops can poll.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| RuntimeError::Ipc(format!("creating node {name}: {e:?}")))?;
        Ok(Self {
            node,
            prefix: prefix.to_string(),
            delivery: Delivery::from_env(),
        })
    }

    /// How this process's publishers treat a full subscriber.
    pub fn delivery(&self) -> Delivery {
        self.delivery
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    fn service_name(name: &str) -> Result<ServiceName, RuntimeError> {
        ServiceName::new(name).map_err(|e| RuntimeError::Ipc(format!("service {name:?}: {e:?}")))
    }

    fn pubsub<T: ZeroCopySend + Debug + 'static>(
        &self,
        name: &str,
        rate: Rate,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        RuntimeError,
    > {
        self.node
            .service_builder(&Self::service_name(name)?)
            .publish_subscribe::<T>()
            .max_publishers(4)
            .max_subscribers(8)
            .max_nodes(16)
            .history_size(rate.history())
            .subscriber_max_buffer_size(rate.buffer())
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(self.delivery.of(rate) == Delivery::Overwrite)
            .open_or_create()
            .map_err(|e| RuntimeError::Ipc(format!("opening service {name}: {e:?}")))
    }

    /// A publisher on `name` that also wakes the service's waiting subscribers.
    pub fn output<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        name: &str,
        rate: Rate,
    ) -> Result<Output<T>, RuntimeError> {
        let backpressure = match self.delivery.of(rate) {
            Delivery::Overwrite => BackpressureStrategy::DiscardData,
            Delivery::Block => BackpressureStrategy::RetryUntilDelivered,
        };
        let publisher = self
            .pubsub::<T>(name, rate)?
            .publisher_builder()
            .max_loaned_samples(2)
            .backpressure_strategy(backpressure)
            .create()
            .map_err(|e| RuntimeError::Ipc(format!("publisher on {name}: {e:?}")))?;
        Ok(Output {
            name: name.to_string(),
            publisher,
            doorbell: Doorbell::open(&self.prefix, name)?,
            sent: 0,
            blocking: self.delivery.of(rate) == Delivery::Block,
        })
    }

    /// A subscriber on `name` with a doorbell that a stage loop can wait on. It
    /// first receives the service's history (what was published before it joined,
    /// up to [`Rate::buffer`] messages), then everything new.
    pub fn input<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        name: &str,
        rate: Rate,
    ) -> Result<Input<T>, RuntimeError> {
        self.subscribe(name, rate, rate.history())
    }

    /// Like [`Ipc::input`] but without the history: only what is published
    /// after it joined.
    pub fn input_from_now<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        name: &str,
        rate: Rate,
    ) -> Result<Input<T>, RuntimeError> {
        self.subscribe(name, rate, 0)
    }

    fn subscribe<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        name: &str,
        rate: Rate,
        history: usize,
    ) -> Result<Input<T>, RuntimeError> {
        let subscriber = self
            .pubsub::<T>(name, rate)?
            .subscriber_builder()
            .buffer_size(rate.buffer())
            .history_request(history)
            .create()
            .map_err(|e| RuntimeError::Ipc(format!("subscriber on {name}: {e:?}")))?;
        Ok(Input {
            name: name.to_string(),
            subscriber,
            doorbell: Doorbell::open(&self.prefix, name)?,
            received: std::cell::Cell::new(0),
        })
    }
}

/// A publisher plus the doorbell that wakes its subscribers.
pub struct Output<T: ZeroCopySend + Debug + 'static> {
    name: String,
    publisher: Publisher<ipc::Service, T, ()>,
    doorbell: Doorbell,
    sent: u64,
    /// Sends wait for room ([`Delivery::Block`]).
    blocking: bool,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> Output<T> {
    /// Copies `value` into a shared-memory sample, delivers it and wakes waiting
    /// subscribers (for small messages; large ones are written in place with
    /// [`Output::publish_in_place`]).
    pub fn send(&mut self, value: &T) -> Result<(), RuntimeError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| RuntimeError::Ipc(format!("loan on {}: {e:?}", self.name)))?;
        let sample = sample.write_payload(*value);
        self.deliver(sample)
    }

    fn deliver(
        &mut self,
        sample: iceoryx2::sample_mut::SampleMut<ipc::Service, T, ()>,
    ) -> Result<(), RuntimeError> {
        // A stop request must not interrupt a send that waits for room: it is
        // held back until the message is out, then handled as usual.
        let deferred = self.blocking.then(crate::signals::Deferred::new);
        let sent = sample.send();
        drop(deferred);
        sent.map_err(|e| RuntimeError::Ipc(format!("send on {}: {e:?}", self.name)))?;
        self.sent += 1;
        self.doorbell.ring();
        Ok(())
    }
}

impl<T: ZeroCopySend + hybrot_ipc_schema::PlainData + Debug + Copy + 'static> Output<T> {
    /// Loans a shared-memory sample, lets `fill` write the message straight into
    /// it (no copy), and delivers it. `fill` sees whatever the slot held before
    /// (zeros, or an older message of this service) and must set every field a
    /// reader looks at; `false` from it cancels the send.
    pub fn publish_in_place(
        &mut self,
        fill: impl FnOnce(&mut T) -> bool,
    ) -> Result<bool, RuntimeError> {
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| RuntimeError::Ipc(format!("loan on {}: {e:?}", self.name)))?;
        // SAFETY: the slot lies in a shared-memory segment that the OS zeroed when
        // it was created and that since then only ever held whole `T` values, so
        // every byte is initialised; `T: PlainData` says any bytes are a valid `T`.
        let payload = unsafe { sample.payload_mut().assume_init_mut() };
        if !fill(payload) {
            return Ok(false);
        }
        // SAFETY: as above: the payload is an initialised `T`.
        let sample = unsafe { sample.assume_init() };
        self.deliver(sample)?;
        Ok(true)
    }
}

impl<T: ZeroCopySend + Debug + Copy + 'static> Output<T> {
    /// Connects subscribers that joined since the last send and hands them the
    /// history. iceoryx2 does this only inside a send, so a publisher that sends
    /// rarely (card info, the guard's writes) must call this from its loop, or a
    /// restarted recorder never receives what it published.
    pub fn update_connections(&self) {
        let _ = iceoryx2::port::update_connections::UpdateConnections::update_connections(
            &self.publisher,
        );
    }

    pub fn sent(&self) -> u64 {
        self.sent
    }

    pub fn name(&self) -> &str {
        &self.name
    }
}

/// A subscriber plus the doorbell its publisher rings.
pub struct Input<T: ZeroCopySend + Debug + 'static> {
    name: String,
    subscriber: Subscriber<ipc::Service, T, ()>,
    doorbell: Doorbell,
    received: std::cell::Cell<u64>,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> Input<T> {
    /// The next message, copied out of shared memory, or None when none is waiting.
    pub fn receive(&self) -> Result<Option<T>, RuntimeError> {
        match self.subscriber.receive() {
            Ok(Some(sample)) => {
                self.received.set(self.received.get() + 1);
                Ok(Some(*sample.payload()))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(RuntimeError::Ipc(format!(
                "receive on {}: {e:?}",
                self.name
            ))),
        }
    }

    /// Whether a sample is waiting (without taking it).
    pub fn has_samples(&self) -> Result<bool, RuntimeError> {
        self.subscriber
            .has_samples()
            .map_err(|e| RuntimeError::Ipc(format!("has_samples on {}: {e:?}", self.name)))
    }

    /// Runs `f` on the next message where it lies in shared memory (no copy),
    /// if one is waiting.
    pub fn receive_with<R>(&self, f: impl FnOnce(&T) -> R) -> Result<Option<R>, RuntimeError> {
        match self.subscriber.receive() {
            Ok(Some(sample)) => {
                self.received.set(self.received.get() + 1);
                Ok(Some(f(sample.payload())))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(RuntimeError::Ipc(format!(
                "receive on {}: {e:?}",
                self.name
            ))),
        }
    }

    /// What a stage loop waits on for this input ([`crate::run_loop`]).
    pub fn doorbell(&self) -> &Doorbell {
        &self.doorbell
    }

    pub fn received(&self) -> u64 {
        self.received.get()
    }

    pub fn name(&self) -> &str {
        &self.name
    }
}

#[cfg(test)]
#[allow(clippy::expect_used, clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::path::Path as StdPath;

    #[test]
    fn root_keeps_iceoryx2_s_directory_and_everyone_else_gets_their_own() {
        assert_eq!(default_root(0), StdPath::new("/tmp/iceoryx2"));
        assert_eq!(default_root(1001), StdPath::new("/tmp/iceoryx2-1001"));
        assert_eq!(default_prefix(0), "hybrot_");
        assert_eq!(default_prefix(1001), "hybrot1001_");
        for p in [default_prefix(4_294_967_294), unique_prefix(4_194_304)] {
            validate_prefix(&p).expect("the defaults are valid prefixes");
        }
    }

    #[test]
    fn a_root_that_is_a_file_or_relative_is_refused_before_iceoryx2_sees_it() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("plain");
        std::fs::write(&file, b"").unwrap();
        let text = check_root(&file).expect_err("a file").to_string();
        assert!(
            text.contains("not an absolute path to a directory"),
            "{text}"
        );
        assert!(check_root(StdPath::new("relative/root")).is_err());
        // Absent but creatable, and present and ours: fine.
        check_root(&dir.path().join("new/deeper")).expect("creatable");
        check_root(dir.path()).expect("ours");
    }

    #[test]
    fn the_not_writable_error_names_the_directory_its_owner_mode_and_the_ways_out() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o750)).unwrap();
        let text = not_writable(dir.path(), StdPath::new("/tmp/iceoryx2")).to_string();
        let me = user_name(effective_uid());
        assert!(text.contains(&dir.path().display().to_string()), "{text}");
        assert!(text.contains(&format!("owned by {me}")), "{text}");
        assert!(text.contains("mode 0750"), "{text}");
        assert!(text.contains("set HYBROT_IPC_ROOT"), "{text}");
        assert!(text.contains("remove /tmp/iceoryx2"), "{text}");
        assert_eq!(user_name(0), "root (uid 0)");
        assert_eq!(user_name(3_999_999_999), "uid 3999999999");
    }

    #[test]
    fn a_node_opens_under_a_root_of_its_own_and_cleaning_up_removes_its_files() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("iox");
        let prefix = format!("tr{}_", std::process::id());
        {
            let ipc = Ipc::open_in("hybrot-test", &prefix, &root).expect("node");
            let _out = ipc
                .output::<u64>("test/root", Rate::Sparse)
                .expect("service");
            assert!(
                root.join("nodes").is_dir(),
                "iceoryx2 used the root we gave"
            );
        }
        remove_prefix_resources_in(&prefix, &root);
        let left: Vec<_> = std::fs::read_dir("/dev/shm")
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
            .map(|e| e.path())
            .collect();
        assert!(left.is_empty(), "{left:?}");
    }
}
