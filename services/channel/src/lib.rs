//! The V2X stage of v2xfuse (docs/model.md §4): what the ego learns from other
//! vehicles and what goes wrong on the way.
//!
//! - [`config`]: [`ChannelConfig`], the `[channel]` section (`cpm`, `gnss`,
//!   `link`), defaults from docs/model.md §4 and CV2X.md §2;
//! - [`cpm`]: [`CpmGenerator`], one per transmitting CAV, packs its fused
//!   view (or its sensors' lists) into a [`ipc_types::Cpm`] relative to its
//!   GNSS fix, with the `all` / `etsi` inclusion rules and counted overflow
//!   (docs/model.md §4.1);
//! - [`gnss`]: [`GnssModel`], every vehicle's fix per tick, `none` / `iid` /
//!   `gauss-markov` (docs/model.md §4.2);
//! - [`link`]: the [`ChannelModel`] interface and its models by name
//!   (`ideal`, `fixed-pdr`, `cv2x-mode4`), the per-link Bernoulli draw
//!   [`delivered`] and the per-50 m statistics [`LinkStats`] (docs/model.md §4.3);
//! - [`cv2x`]: the analytical C-V2X Mode 4 PDR model of CV2X.md, computed
//!   once per configuration and tabulated by [`link::Cv2xTable`].
//!
//! Every random draw comes from `v2x_common::rng::stream_rng` keyed by run
//! seed, stream, entity and tick (GNSS: the vehicle; packet loss: the
//! (transmitter, receiver) pair), so results do not depend on process
//! layout or order and scenarios share draws (docs/model.md §6). The crate has no
//! global state and no clock.

pub mod config;
pub mod cpm;
pub mod cv2x;
pub mod error;
pub mod gnss;
pub mod link;
pub mod pipeline;

pub use config::{
    BetaSource, ChannelConfig, Content, CpmConfig, GnssConfig, GnssKind, Inclusion, LinkConfig,
    LinkKind, OverflowRule,
};
pub use cpm::{CpmGenerator, CpmStats, fused_view, track_list};
pub use error::ChannelError;
pub use gnss::GnssModel;
pub use link::{
    BinPdr, BurstySplit, ChannelModel, Cv2xTable, FixedPdr, Ideal, LinkStats, VehicleIndex,
    channel_from_config, deliver_to, delivered, link_distance, link_uniform,
};
