//! Every call the floor makes into the `transport` crate (iceoryx2), in one
//! place so that a change of the transport's API (e.g. data samples
//! published without an event notification, read in place) is adapted here
//! only. Today's public API: `Endpoint::publisher`/`subscriber` with
//! explicit `ServiceLimits`, `Publisher::publish_with` (write in place,
//! sequence + publish stamp, send, notify), `Subscriber::receive` (validated
//! sample by reference) and `Subscriber::wait` (one listener).

use std::time::Duration;

use transport::{Endpoint, Publisher, RunConfig, ServiceLimits, Subscriber, now_ns};

use crate::payload::{PING_STAGE, PONG_STAGE, Payload};

/// How a receiver learns that a sample is there.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// Sleep on the event (`Subscriber::wait`, one listener).
    Event,
    /// Poll `receive()` in a loop without sleeping (opt-in busy-wait).
    Busy,
}

impl Wake {
    /// Name on command lines.
    pub fn name(self) -> &'static str {
        match self {
            Wake::Event => "event",
            Wake::Busy => "busy",
        }
    }
    /// Parses [`Wake::name`].
    pub fn parse(s: &str) -> Option<Wake> {
        match s {
            "event" => Some(Wake::Event),
            "busy" => Some(Wake::Busy),
            _ => None,
        }
    }
}

/// Limits of the two floor topics: one sample in flight, the defaults
/// otherwise.
pub fn limits() -> ServiceLimits {
    ServiceLimits::default()
}

/// The two service names of one ping-pong pair under `run`.
pub fn names(run: &RunConfig, tag: &str) -> (String, String) {
    (
        format!("{}/bench/{tag}/ping", run.prefix),
        format!("{}/bench/{tag}/pong", run.prefix),
    )
}

const TIMEOUT: Duration = Duration::from_secs(10);

/// Waits for and takes the next valid sample; `f` sees it in place with its
/// receive time. Errors after [`TIMEOUT`] without one.
fn receive_with<T: Payload, R>(
    sub: &mut Subscriber<T>,
    wake: Wake,
    f: impl FnOnce(&T, u64) -> R,
) -> Result<R, String> {
    let deadline = now_ns() + TIMEOUT.as_nanos() as u64;
    let mut spins = 0u32;
    loop {
        if let Some(r) = sub.receive().map_err(|e| e.to_string())? {
            let at = r.received_ns();
            return Ok(f(&r, at));
        }
        match wake {
            Wake::Event => {
                if !sub.wait(TIMEOUT).map_err(|e| e.to_string())? {
                    return Err(format!("{}: nothing within {TIMEOUT:?}", sub.service()));
                }
            }
            Wake::Busy => {
                spins = spins.wrapping_add(1);
                if spins.is_multiple_of(4096) && now_ns() > deadline {
                    return Err(format!("{}: nothing within {TIMEOUT:?}", sub.service()));
                }
                std::hint::spin_loop();
            }
        }
    }
}

/// The measuring side: publishes pings, receives echoes.
pub struct Ping<T: Payload> {
    publisher: Publisher<T>,
    sub: Subscriber<T>,
    wake: Wake,
    _ep: Endpoint,
}

impl<T: Payload> Ping<T> {
    /// Creates both topics of `tag` (ping publisher, pong subscriber). Call
    /// before the echo opens them.
    pub fn new(run: &RunConfig, tag: &str, wake: Wake) -> Result<Self, String> {
        let (ping, pong) = names(run, tag);
        let ep = Endpoint::new(run, &format!("ping-{tag}")).map_err(|e| e.to_string())?;
        let publisher = ep
            .publisher::<T>(&ping, &limits(), Some(PING_STAGE))
            .map_err(|e| e.to_string())?;
        let sub = ep
            .subscriber::<T>(&pong, &limits())
            .map_err(|e| e.to_string())?;
        Ok(Ping {
            publisher,
            sub,
            wake,
            _ep: ep,
        })
    }

    /// Writes the ping of `tick` in place and publishes it (the publisher
    /// stamps `header.stamps[PING_STAGE].publish_ns`).
    pub fn send(&mut self, tick: u64, entries: usize) -> Result<(), String> {
        self.publisher
            .publish_with(|m| m.fill(tick, entries))
            .map(|_| ())
            .map_err(|e| e.to_string())
    }

    /// Waits for the echo of `tick`; returns its hop (echo publish stamp to
    /// receive), ns.
    pub fn receive(&mut self, tick: u64) -> Result<u64, String> {
        let (got, hop) = receive_with(&mut self.sub, self.wake, |m, at| {
            (
                m.header().tick,
                at.saturating_sub(m.header().stamp(PONG_STAGE).publish_ns),
            )
        })?;
        if got != tick {
            return Err(format!("echo of tick {got} instead of {tick}"));
        }
        Ok(hop)
    }

    /// Samples rejected or lost so far (0 expected).
    pub fn faults(&self) -> u64 {
        let s = self.sub.stats();
        s.rejected + s.gaps + s.out_of_order
    }
}

/// The echo side: receives pings and publishes each back (the used bytes
/// copied into a fresh loan; the publisher stamps
/// `header.stamps[PONG_STAGE].publish_ns`).
pub struct Pong<T: Payload> {
    publisher: Publisher<T>,
    sub: Subscriber<T>,
    wake: Wake,
    _ep: Endpoint,
}

impl<T: Payload> Pong<T> {
    /// Opens both topics of `tag`.
    pub fn new(run: &RunConfig, tag: &str, wake: Wake) -> Result<Self, String> {
        let (ping, pong) = names(run, tag);
        let ep = Endpoint::new(run, &format!("pong-{tag}")).map_err(|e| e.to_string())?;
        let sub = ep
            .subscriber::<T>(&ping, &limits())
            .map_err(|e| e.to_string())?;
        let publisher = ep
            .publisher::<T>(&pong, &limits(), Some(PONG_STAGE))
            .map_err(|e| e.to_string())?;
        Ok(Pong {
            publisher,
            sub,
            wake,
            _ep: ep,
        })
    }

    /// Echoes one ping.
    pub fn echo_one(&mut self) -> Result<(), String> {
        let publisher = &mut self.publisher;
        receive_with(&mut self.sub, self.wake, |m, _| {
            let n = m.used_len();
            publisher
                .publish_with(|out| {
                    bytemuck::bytes_of_mut(out)[..n].copy_from_slice(&bytemuck::bytes_of(m)[..n]);
                })
                .map(|_| ())
                .map_err(|e| e.to_string())
        })?
    }
}
