//! The iceoryx2 plumbing: one node per process, every service declared with
//! the same settings by every process, publishers that notify, subscribers
//! that can be waited on.
//!
//! iceoryx2 requires two processes to declare a service with compatible
//! settings, so every service is opened here and nowhere else.

use std::fmt::Debug;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::RuntimeError;

/// The environment variable that isolates one pipeline's shared memory from
/// another's (tests run pipelines side by side under distinct prefixes).
pub const PREFIX_ENV: &str = "HYBROT_IPC_PREFIX";
/// Prefix used when [`PREFIX_ENV`] is not set.
pub const DEFAULT_PREFIX: &str = "hybrot_";

/// How deep a service's buffers and history are: high-rate sample streams need
/// room for a recorder that stalls for a few hundred ms, events need little.
///
/// Every service keeps a history as deep as its buffers: a subscriber that joins
/// late (a restarted stage) is handed what was published while it was down, so
/// a recorder restarted within the history loses nothing and a restarted window
/// stage resumes without a gap. Consumers that act on the world (control's
/// events, inject's commands and samples) subscribe with [`Ipc::input_from_now`]
/// instead: a stale command must never reach a neuron.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rate {
    /// The acquired samples: the one stream the recording must hold whole.
    Samples,
    /// Label, window and normalised-sample streams (thousands of messages per second).
    Stream,
    /// Events, commands, outputs, health (a few per second).
    Sparse,
}

impl Rate {
    /// Buffer and history depth, in messages.
    pub fn buffer(self) -> usize {
        match self {
            // 8192 blocks of at least one sample: >= 0.8 s at 10 kHz, the longest a
            // restarted recorder may take to subscribe again without a gap.
            Rate::Samples => 8192,
            // >= 0.4 s at 10 kHz.
            Rate::Stream => 4096,
            Rate::Sparse => 256,
        }
    }
}

/// The prefix of this process's iceoryx2 resources.
pub fn prefix_from_env() -> String {
    std::env::var(PREFIX_ENV).unwrap_or_else(|_| DEFAULT_PREFIX.to_string())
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

/// Where iceoryx2 keeps its files besides shared memory.
const ICEORYX2_ROOT: &str = "/tmp/iceoryx2";

/// Removes every file a pipeline under `prefix` left in `/dev/shm` and
/// `/tmp/iceoryx2` (iceoryx2 keeps a management segment per prefix after its
/// last node is gone, and a process killed with -9 leaves its ports). Call it
/// only once every process of that pipeline has exited. Returns the number
/// of files removed.
pub fn remove_prefix_resources(prefix: &str) -> usize {
    if validate_prefix(prefix).is_err() {
        return 0;
    }
    let mut removed = remove_matching(std::path::Path::new("/dev/shm"), prefix, false);
    removed += remove_matching(std::path::Path::new(ICEORYX2_ROOT), prefix, true);
    removed
}

fn remove_matching(dir: &std::path::Path, prefix: &str, recurse: bool) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let path = entry.path();
        let is_dir = entry.file_type().is_ok_and(|t| t.is_dir());
        if is_dir && recurse {
            removed += remove_matching(&path, prefix, true);
            // Node directories are named by id, not prefix: drop them once empty.
            if dir != std::path::Path::new(ICEORYX2_ROOT) {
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

/// One process's connection to the pipeline.
pub struct Ipc {
    node: Node<ipc::Service>,
    prefix: String,
}

impl Debug for Ipc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ipc").field("prefix", &self.prefix).finish()
    }
}

impl Ipc {
    /// Creates the node `name` under `prefix`. Creating a node also removes
    /// the resources of dead nodes (a stage killed with -9), so a restarted
    /// stage finds its services clean.
    pub fn open(name: &str, prefix: &str) -> Result<Self, RuntimeError> {
        validate_prefix(prefix)?;
        iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Warn);
        let mut config = Config::default();
        config.global.prefix = FileName::new(prefix.as_bytes())
            .map_err(|e| RuntimeError::Ipc(format!("prefix {prefix:?}: {e:?}")))?;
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
        })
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
            .history_size(rate.buffer())
            .subscriber_max_buffer_size(rate.buffer())
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| RuntimeError::Ipc(format!("opening service {name}: {e:?}")))
    }

    fn event(
        &self,
        name: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, RuntimeError>
    {
        self.node
            .service_builder(&Self::service_name(name)?)
            .event()
            .max_notifiers(4)
            .max_listeners(8)
            .max_nodes(16)
            .open_or_create()
            .map_err(|e| RuntimeError::Ipc(format!("opening event service {name}: {e:?}")))
    }

    /// A publisher on `name` that also wakes the service's waiting subscribers.
    pub fn output<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        name: &str,
        rate: Rate,
    ) -> Result<Output<T>, RuntimeError> {
        let publisher = self
            .pubsub::<T>(name, rate)?
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(|e| RuntimeError::Ipc(format!("publisher on {name}: {e:?}")))?;
        let notifier = self
            .event(name)?
            .notifier_builder()
            .create()
            .map_err(|e| RuntimeError::Ipc(format!("notifier on {name}: {e:?}")))?;
        Ok(Output {
            name: name.to_string(),
            publisher,
            notifier,
            sent: 0,
        })
    }

    /// A subscriber on `name` with a listener that a stage loop can wait on. It
    /// first receives the service's history (what was published before it joined,
    /// up to [`Rate::buffer`] messages), then everything new.
    pub fn input<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        name: &str,
        rate: Rate,
    ) -> Result<Input<T>, RuntimeError> {
        self.subscribe(name, rate, rate.buffer())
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
        let listener = self
            .event(name)?
            .listener_builder()
            .create()
            .map_err(|e| RuntimeError::Ipc(format!("listener on {name}: {e:?}")))?;
        Ok(Input {
            name: name.to_string(),
            subscriber,
            listener,
            received: std::cell::Cell::new(0),
        })
    }
}

/// A publisher plus the notifier that wakes its subscribers.
pub struct Output<T: ZeroCopySend + Debug + 'static> {
    name: String,
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    sent: u64,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> Output<T> {
    /// Copies `value` into a shared-memory sample, delivers it and wakes waiting subscribers.
    pub fn send(&mut self, value: &T) -> Result<(), RuntimeError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| RuntimeError::Ipc(format!("loan on {}: {e:?}", self.name)))?;
        let sample = sample.write_payload(*value);
        sample
            .send()
            .map_err(|e| RuntimeError::Ipc(format!("send on {}: {e:?}", self.name)))?;
        self.sent += 1;
        // A failed wake-up is not a lost message: waiting subscribers also time out and poll.
        let _ = self.notifier.notify();
        Ok(())
    }

    pub fn sent(&self) -> u64 {
        self.sent
    }

    pub fn name(&self) -> &str {
        &self.name
    }
}

/// A subscriber plus the listener its publisher notifies.
pub struct Input<T: ZeroCopySend + Debug + 'static> {
    name: String,
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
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

    /// Runs `f` on the next message in place (no copy), if one is waiting.
    /// Whether a sample is waiting (without taking it).
    pub fn has_samples(&self) -> Result<bool, RuntimeError> {
        self.subscriber
            .has_samples()
            .map_err(|e| RuntimeError::Ipc(format!("has_samples on {}: {e:?}", self.name)))
    }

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

    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    pub fn received(&self) -> u64 {
        self.received.get()
    }

    pub fn name(&self) -> &str {
        &self.name
    }
}
