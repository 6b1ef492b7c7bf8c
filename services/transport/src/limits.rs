//! Explicit service limits. iceoryx2 keeps the QoS of whoever creates a
//! service first and makes later openers check theirs against it, and its
//! defaults are small (a subscriber buffer of 2 samples that overflows
//! silently). So every service is created and opened with a
//! [`ServiceLimits`], and the sizes of the pipeline's topics live in one
//! table, [`topic_limits`], used by the launcher (which pre-creates the
//! services) and by every stage (which opens them).

use ipc_types::services;

use crate::error::TransportError;

/// The QoS of one service (publish-subscribe plus its paired event service).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceLimits {
    /// Publishers at most (publish-subscribe).
    pub max_publishers: usize,
    /// Subscribers at most (publish-subscribe).
    pub max_subscribers: usize,
    /// Nodes (processes, roughly) that may open the service at once; the
    /// launcher's node counts too.
    pub max_nodes: usize,
    /// Samples a subscriber queues before the oldest is overwritten
    /// ([`ServiceLimits::safe_overflow`]) or the publisher blocks. Size it for
    /// the samples published per tick times the ticks a reader may lag.
    pub subscriber_max_buffer_size: usize,
    /// Samples a subscriber may hold (borrowed [`crate::Received`]) at once.
    pub subscriber_max_borrowed_samples: usize,
    /// Samples a publisher may hold loaned at once.
    pub publisher_max_loaned_samples: usize,
    /// Samples a late subscriber receives on connection (0 = none).
    pub history_size: usize,
    /// When a subscriber's buffer is full: overwrite its oldest sample
    /// (`true`; the loss shows as a gap in `header.sequence`) or make the
    /// publisher wait until there is space (`false`).
    pub safe_overflow: bool,
    /// Listeners at most on the paired event service (one per subscriber).
    pub max_listeners: usize,
    /// Notifiers at most on the paired event service (one per publisher).
    pub max_notifiers: usize,
}

impl Default for ServiceLimits {
    /// One sample per tick, one publisher, a few readers: 2 publishers (a
    /// restarted stage may overlap its predecessor), 8 subscribers, 20
    /// nodes, a buffer of 8 samples (0.8 s at 10 Hz), no history (the
    /// launcher connects every reader before tick 0, and a replayed old
    /// tick would be a duplicate input).
    fn default() -> Self {
        ServiceLimits {
            max_publishers: 2,
            max_subscribers: 8,
            max_nodes: 20,
            subscriber_max_buffer_size: 8,
            subscriber_max_borrowed_samples: 4,
            publisher_max_loaned_samples: 2,
            history_size: 0,
            safe_overflow: true,
            max_listeners: 8,
            max_notifiers: 2,
        }
    }
}

impl ServiceLimits {
    /// Limits for a topic that carries up to `per_tick` samples per tick:
    /// the default with a buffer of `4 * per_tick` samples (at least 8), so a
    /// reader may lag several ticks before anything is overwritten.
    pub fn per_tick(per_tick: usize) -> Self {
        ServiceLimits {
            subscriber_max_buffer_size: (4 * per_tick).max(8),
            ..ServiceLimits::default()
        }
    }

    /// Rejects zero sizes and listener/notifier counts below the
    /// subscriber/publisher counts (each port pairs with one).
    pub fn validate(&self) -> Result<(), TransportError> {
        let positive = [
            ("max_publishers", self.max_publishers),
            ("max_subscribers", self.max_subscribers),
            ("max_nodes", self.max_nodes),
            (
                "subscriber_max_buffer_size",
                self.subscriber_max_buffer_size,
            ),
            (
                "subscriber_max_borrowed_samples",
                self.subscriber_max_borrowed_samples,
            ),
            (
                "publisher_max_loaned_samples",
                self.publisher_max_loaned_samples,
            ),
        ];
        for (field, value) in positive {
            if value == 0 {
                return Err(TransportError::Limits {
                    field,
                    value,
                    reason: "must be >= 1",
                });
            }
        }
        if self.max_listeners < self.max_subscribers {
            return Err(TransportError::Limits {
                field: "max_listeners",
                value: self.max_listeners,
                reason: "must be >= max_subscribers (one listener per subscriber)",
            });
        }
        if self.max_notifiers < self.max_publishers {
            return Err(TransportError::Limits {
                field: "max_notifiers",
                value: self.max_notifiers,
                reason: "must be >= max_publishers (one notifier per publisher)",
            });
        }
        Ok(())
    }
}

/// The limits of a pipeline topic (an [`ipc_types::services`] topic name,
/// optionally with a `/<shard>` suffix). Unknown topics get the default.
///
/// Consumers read their inputs in place and hold the samples of a tick
/// until they have finished it (zero-copy), so every topic lets a
/// subscriber borrow as many samples as its buffer holds
/// (`subscriber_max_borrowed_samples = subscriber_max_buffer_size`).
/// iceoryx2 sizes a publisher's data segment for the worst case,
/// `max_subscribers x (buffer + borrowed) + loaned` chunks, so the
/// subscriber counts are the real consumers plus one (a restarted
/// stage may overlap its predecessor) rather than a round default; the
/// segment is virtual memory, and only the chunks in use are touched.
///
/// - `ground_truth`: one frame per tick, read by every sensing shard, the
///   channel and eval: 16 subscribers, 32 nodes, buffer 8.
/// - `ego_tracks/<i>`: one list per onboard sensor per tick (5 sensors),
///   read by fusion and eval: buffer 32.
/// - `cav_views/<i>`: one list per CAV each tick (tens), read by the
///   channel: buffer 256.
/// - `delivered_cpms`, `truth_labels`: one sample per CPM or per list each
///   tick (tens), read by fusion and eval or the channel and eval: buffer
///   256.
/// - `gnss`, `links`, `fused`: one sample per tick: buffer 8.
/// - `done/*` markers: buffer 8, 16 subscribers (`done/control` is read by
///   every process of a run with up to 8 shards), a listener each.
pub fn topic_limits(topic: &str) -> ServiceLimits {
    let base = topic.split('/').next().unwrap_or(topic);
    let d = ServiceLimits::default();
    let limits = match base {
        services::GROUND_TRUTH => ServiceLimits {
            max_subscribers: 16,
            max_listeners: 16,
            max_nodes: 32,
            ..d
        },
        services::EGO_TRACKS => ServiceLimits {
            max_subscribers: 4,
            max_listeners: 4,
            ..ServiceLimits::per_tick(8)
        },
        services::CAV_VIEWS => ServiceLimits {
            max_subscribers: 3,
            max_listeners: 3,
            ..ServiceLimits::per_tick(64)
        },
        services::DELIVERED_CPMS | services::TRUTH_LABELS => ServiceLimits {
            max_subscribers: 4,
            max_listeners: 4,
            ..ServiceLimits::per_tick(64)
        },
        services::GNSS | services::LINKS | services::FUSED => ServiceLimits {
            max_subscribers: 4,
            max_listeners: 4,
            ..d
        },
        // `done/control` is read by every process (up to 8 shards, world,
        // channel, fusion, eval), the other markers by their consumers and
        // the launcher.
        services::DONE => ServiceLimits {
            max_subscribers: 16,
            max_listeners: 16,
            max_nodes: 32,
            ..d
        },
        _ => d,
    };
    ServiceLimits {
        subscriber_max_borrowed_samples: limits.subscriber_max_buffer_size,
        ..limits
    }
}

/// The limits of a process's wake-up service ([`crate::Endpoint::wake`]):
/// two listeners (a restarted process may overlap its predecessor), a
/// notifier per producer (up to 8 sensing shards, world, channel, fusion,
/// the launcher, with room for restarts), 32 nodes.
pub fn wake_limits() -> ServiceLimits {
    ServiceLimits {
        max_subscribers: 2,
        max_listeners: 2,
        max_notifiers: 24,
        max_nodes: 32,
        ..ServiceLimits::default()
    }
}

/// [`topic_limits`] of a full service name `<run prefix>/<topic>[/<shard>]`
/// (as built by [`ipc_types::services::service_name`]).
pub fn service_limits(run: &crate::RunConfig, service: &str) -> ServiceLimits {
    let topic = service
        .strip_prefix(run.prefix.as_str())
        .and_then(|s| s.strip_prefix('/'))
        .unwrap_or(service);
    topic_limits(topic)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_table_are_valid() {
        ServiceLimits::default().validate().unwrap();
        for t in [
            services::GROUND_TRUTH,
            services::EGO_TRACKS,
            "cav_views/3",
            services::DELIVERED_CPMS,
            services::GNSS,
            services::FUSED,
            services::TRUTH_LABELS,
            "unknown",
        ] {
            topic_limits(t).validate().unwrap();
        }
        assert_eq!(topic_limits("cav_views/7").subscriber_max_buffer_size, 256);
        for t in [
            services::GROUND_TRUTH,
            "cav_views/1",
            services::FUSED,
            "done/x",
        ] {
            let l = topic_limits(t);
            assert_eq!(
                l.subscriber_max_borrowed_samples, l.subscriber_max_buffer_size,
                "{t}: a consumer may hold every queued sample while it works"
            );
        }
        wake_limits().validate().unwrap();
        assert_eq!(ServiceLimits::per_tick(1).subscriber_max_buffer_size, 8);
        let run = crate::RunConfig::unique("lim");
        let name = services::shard_service_name(&run.prefix, services::CAV_VIEWS, 2);
        assert_eq!(
            service_limits(&run, &name),
            topic_limits(services::CAV_VIEWS)
        );
    }

    #[test]
    fn invalid_limits_name_the_field() {
        let l = ServiceLimits {
            subscriber_max_buffer_size: 0,
            ..Default::default()
        };
        assert!(
            l.validate()
                .unwrap_err()
                .to_string()
                .contains("subscriber_max_buffer_size = 0")
        );
        let l = ServiceLimits {
            max_listeners: 1,
            ..Default::default()
        };
        assert!(
            l.validate()
                .unwrap_err()
                .to_string()
                .contains("max_listeners")
        );
    }
}
