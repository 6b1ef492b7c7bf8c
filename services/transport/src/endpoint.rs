//! [`Endpoint`]: one iceoryx2 node of a process, and the one helper through
//! which every service is created or opened ([`Endpoint::service`]).
//!
//! A topic is a publish-subscribe service for a [`Message`] type plus an
//! event service of the same name (iceoryx2 keys services by name *and*
//! messaging pattern, so they do not clash): publish-subscribe has no
//! wake-up of its own, so each [`crate::Publisher`] notifies the event
//! service after sending and each [`crate::Subscriber`] listens on it.

use iceoryx2::node::{Node, NodeBuilder};
use iceoryx2::prelude::{NodeName, ServiceName, SignalHandlingMode, ipc};
use iceoryx2::service::port_factory::{event, publish_subscribe};
use ipc_types::Stage;

use crate::error::TransportError;
use crate::limits::ServiceLimits;
use crate::message::Message;
use crate::port::{Publisher, Subscriber};
use crate::run::RunConfig;
use crate::wake::WakeService;

/// One iceoryx2 node (usually one per process) inside a run. Not `Send`:
/// create it on the thread that uses it and its ports.
pub struct Endpoint {
    node: Node<ipc::Service>,
    run: RunConfig,
}

impl core::fmt::Debug for Endpoint {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Endpoint")
            .field("node", self.node.name())
            .field("prefix", &self.run.prefix)
            .finish()
    }
}

impl Endpoint {
    /// Creates the node `name` (at most 128 bytes) of `run`. Creating a node
    /// also removes the resources of dead nodes of the run (iceoryx2's
    /// `cleanup_dead_nodes_on_creation`, set by [`RunConfig::iceoryx_config`]).
    /// The node registers no signal handler; see [`crate::Waiter`] for
    /// termination requests.
    pub fn new(run: &RunConfig, name: &str) -> Result<Self, TransportError> {
        Self::with_signals(run, name, SignalHandlingMode::Disabled)
    }

    /// [`Endpoint::new`] for a stage process: the node installs SIGTERM and
    /// SIGINT handlers, so that a termination request is a flag the process
    /// polls ([`Endpoint::termination_requested`]) instead of the default
    /// kill (the stage then stops cleanly and writes its reports).
    pub fn new_handling_termination(run: &RunConfig, name: &str) -> Result<Self, TransportError> {
        Self::with_signals(run, name, SignalHandlingMode::HandleTerminationRequests)
    }

    /// True once SIGTERM or SIGINT arrived in a process whose endpoint was
    /// made with [`Endpoint::new_handling_termination`].
    pub fn termination_requested() -> bool {
        iceoryx2_bb_posix::signal::SignalHandler::termination_requested()
    }

    /// The termination signal that arrived since the last call, if any
    /// (SIGINT or SIGTERM, in a process whose endpoint was made with
    /// [`Endpoint::new_handling_termination`]); like
    /// [`Endpoint::termination_requested`] it takes the flag. The launcher
    /// uses it to stop its fleet and exit with 128 + the signal number.
    pub fn take_termination() -> Option<Termination> {
        use iceoryx2_bb_posix::signal::{NonFatalFetchableSignal, SignalHandler};
        match SignalHandler::last_signal() {
            Some(NonFatalFetchableSignal::Interrupt) => Some(Termination::Interrupt),
            Some(NonFatalFetchableSignal::Terminate) => Some(Termination::Terminate),
            _ => None,
        }
    }

    fn with_signals(
        run: &RunConfig,
        name: &str,
        signals: SignalHandlingMode,
    ) -> Result<Self, TransportError> {
        let config = run.iceoryx_config()?;
        let err = |detail: String| TransportError::Node {
            node: name.to_string(),
            prefix: run.prefix.clone(),
            detail,
        };
        std::fs::create_dir_all(&run.root)
            .map_err(|e| err(format!("cannot create root {}: {e}", run.root.display())))?;
        let node_name =
            NodeName::new(name).map_err(|e| err(format!("invalid node name: {e:?}")))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .signal_handling_mode(signals)
            .create::<ipc::Service>()
            .map_err(|e| err(e.to_string()))?;
        Ok(Endpoint {
            node,
            run: run.clone(),
        })
    }

    /// The run this endpoint belongs to.
    pub fn run(&self) -> &RunConfig {
        &self.run
    }

    /// The underlying iceoryx2 node (for what this crate does not wrap).
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// Opens the topic `name` for messages `T`, creating it with `limits` if
    /// it does not exist yet. If it exists (created by the launcher or another
    /// stage), iceoryx2 checks that its payload type and limits are at least
    /// `limits`, else this fails: use the same [`crate::topic_limits`] everywhere.
    pub fn service<T: Message>(
        &self,
        name: &str,
        limits: &ServiceLimits,
    ) -> Result<Service<T>, TransportError> {
        limits.validate()?;
        let service_name = ServiceName::new(name).map_err(|e| TransportError::Service {
            service: name.to_string(),
            pattern: "publish-subscribe",
            detail: format!("invalid service name: {e:?}"),
        })?;
        let pubsub = self
            .node
            .service_builder(&service_name)
            .publish_subscribe::<T>()
            .max_publishers(limits.max_publishers)
            .max_subscribers(limits.max_subscribers)
            .max_nodes(limits.max_nodes)
            .subscriber_max_buffer_size(limits.subscriber_max_buffer_size)
            .subscriber_max_borrowed_samples(limits.subscriber_max_borrowed_samples)
            .history_size(limits.history_size)
            .enable_safe_overflow(limits.safe_overflow)
            .open_or_create()
            .map_err(|e| TransportError::Service {
                service: name.to_string(),
                pattern: "publish-subscribe",
                detail: e.to_string(),
            })?;
        let event = self
            .node
            .service_builder(&service_name)
            .event()
            .max_listeners(limits.max_listeners)
            .max_notifiers(limits.max_notifiers)
            .max_nodes(limits.max_nodes)
            .open_or_create()
            .map_err(|e| TransportError::Service {
                service: name.to_string(),
                pattern: "event",
                detail: e.to_string(),
            })?;
        Ok(Service {
            name: name.to_string(),
            limits: *limits,
            pubsub,
            event,
        })
    }

    /// Opens the wake-up service `name` (an event service only, no data),
    /// creating it with `limits` (`max_listeners`, `max_notifiers`,
    /// `max_nodes` are used) if it does not exist yet.
    pub fn wake(&self, name: &str, limits: &ServiceLimits) -> Result<WakeService, TransportError> {
        let err = |detail: String| TransportError::Service {
            service: name.to_string(),
            pattern: "event",
            detail,
        };
        let service_name =
            ServiceName::new(name).map_err(|e| err(format!("invalid service name: {e:?}")))?;
        let event = self
            .node
            .service_builder(&service_name)
            .event()
            .max_listeners(limits.max_listeners)
            .max_notifiers(limits.max_notifiers)
            .max_nodes(limits.max_nodes)
            .open_or_create()
            .map_err(|e| err(e.to_string()))?;
        Ok(WakeService {
            name: name.to_string(),
            event,
        })
    }

    /// [`Endpoint::service`] then [`Service::publisher`].
    pub fn publisher<T: Message>(
        &self,
        name: &str,
        limits: &ServiceLimits,
        stage: Option<Stage>,
    ) -> Result<Publisher<T>, TransportError> {
        self.service::<T>(name, limits)?.publisher(stage)
    }

    /// [`Endpoint::service`] then [`Service::subscriber`].
    pub fn subscriber<T: Message>(
        &self,
        name: &str,
        limits: &ServiceLimits,
    ) -> Result<Subscriber<T>, TransportError> {
        self.service::<T>(name, limits)?.subscriber()
    }
}

/// An opened topic: the publish-subscribe and event services of one name.
/// Holding it keeps the services alive (the launcher pre-creates topics and
/// holds them for the whole run, so stages never race to create them).
pub struct Service<T: Message> {
    name: String,
    limits: ServiceLimits,
    pubsub: publish_subscribe::PortFactory<ipc::Service, T, ()>,
    event: event::PortFactory<ipc::Service>,
}

impl<T: Message> core::fmt::Debug for Service<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Service")
            .field("name", &self.name)
            .field("type", &T::NAME)
            .field("limits", &self.limits)
            .finish()
    }
}

impl<T: Message> Service<T> {
    /// The service name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The limits it was opened with.
    pub fn limits(&self) -> &ServiceLimits {
        &self.limits
    }

    /// A publisher and its paired notifier: every sample wakes the
    /// subscribers' listeners. `stage`, if given, is the stage whose
    /// `publish_ns` stamp the publisher writes into every header.
    pub fn publisher(&self, stage: Option<Stage>) -> Result<Publisher<T>, TransportError> {
        self.make_publisher(stage, true)
    }

    /// A publisher that never notifies: the data topics of the stage
    /// processes, whose consumers are woken once per tick by the producer's
    /// completion marker ([`crate::WakeNotifier`], docs/transport.md).
    pub fn quiet_publisher(&self, stage: Option<Stage>) -> Result<Publisher<T>, TransportError> {
        self.make_publisher(stage, false)
    }

    fn make_publisher(
        &self,
        stage: Option<Stage>,
        wakes: bool,
    ) -> Result<Publisher<T>, TransportError> {
        let publisher = self
            .pubsub
            .publisher_builder()
            .max_loaned_samples(self.limits.publisher_max_loaned_samples)
            .create()
            .map_err(|e| self.port_err("publisher", e))?;
        let notifier = if wakes {
            Some(
                self.event
                    .notifier_builder()
                    .create()
                    .map_err(|e| self.port_err("notifier", e))?,
            )
        } else {
            None
        };
        Ok(Publisher::new(
            self.name.clone(),
            publisher,
            notifier,
            stage,
        ))
    }

    /// A subscriber (buffer [`ServiceLimits::subscriber_max_buffer_size`])
    /// and its paired listener (for a [`crate::Waiter`]).
    pub fn subscriber(&self) -> Result<Subscriber<T>, TransportError> {
        self.make_subscriber(true)
    }

    /// A subscriber without a listener: its process is woken by other means
    /// (a [`crate::WakeListener`]), so nothing queues notifications for it.
    pub fn quiet_subscriber(&self) -> Result<Subscriber<T>, TransportError> {
        self.make_subscriber(false)
    }

    fn port_err(&self, port: &'static str, e: impl core::fmt::Display) -> TransportError {
        TransportError::Port {
            port,
            service: self.name.clone(),
            detail: e.to_string(),
        }
    }

    fn make_subscriber(&self, listens: bool) -> Result<Subscriber<T>, TransportError> {
        let subscriber = self
            .pubsub
            .subscriber_builder()
            .buffer_size(self.limits.subscriber_max_buffer_size)
            .create()
            .map_err(|e| self.port_err("subscriber", e))?;
        let listener = if listens {
            Some(
                self.event
                    .listener_builder()
                    .create()
                    .map_err(|e| self.port_err("listener", e))?,
            )
        } else {
            None
        };
        // One sequence record per publisher the service admits (the
        // service's own setting: the first creator's limits win).
        let publishers = iceoryx2::service::port_factory::PortFactory::static_config(&self.pubsub)
            .max_publishers();
        Ok(Subscriber::new(
            self.name.clone(),
            subscriber,
            listener,
            publishers,
        ))
    }
}

/// A termination request by signal (see [`Endpoint::take_termination`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Termination {
    /// SIGINT (Ctrl-C).
    Interrupt,
    /// SIGTERM.
    Terminate,
}

impl Termination {
    /// The signal's number (2 or 15).
    pub fn number(self) -> i32 {
        match self {
            Termination::Interrupt => 2,
            Termination::Terminate => 15,
        }
    }

    /// The signal's name (`SIGINT`, `SIGTERM`).
    pub fn name(self) -> &'static str {
        match self {
            Termination::Interrupt => "SIGINT",
            Termination::Terminate => "SIGTERM",
        }
    }
}
