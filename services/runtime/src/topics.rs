//! Service names of one run and the pre-creation of every service.
//!
//! | topic | type | producer | consumers |
//! |-------|------|----------|-----------|
//! | `ground_truth` | GroundTruthFrame | world | sensing shards, channel, eval |
//! | `ego_tracks/<i>` | TrackList | sensing shard i (if it holds the ego) | fusion, eval |
//! | `truth_labels/ego/<i>` | TruthLabels | sensing shard i | eval |
//! | `cav_views/<i>` | TrackList | sensing shard i | channel |
//! | `truth_labels/views/<i>` | TruthLabels | sensing shard i | channel, eval |
//! | `delivered_cpms` | Cpm | channel | fusion, eval |
//! | `truth_labels/cpms` | TruthLabels | channel | eval |
//! | `gnss` | GnssFixes | channel | fusion, eval |
//! | `links` | LinkReport | channel | eval |
//! | `fused` | FusedList | fusion | eval |
//! | `done/<stage>`, `done/sensing/<i>` | TickDone | each stage but world | downstream, launcher; `done/eval` also world |
//! | `done/control` | TickDone | launcher | every stage (stop request) |

use ipc_types::{
    Cpm, FusedList, GnssFixes, GroundTruthFrame, LinkReport, Stage, TickDone, TrackList,
    TruthLabels, services,
};
use transport::{
    Endpoint, Message, Service, TransportError, WakeService, service_limits, wake_limits,
};

/// Names of one run's topics.
#[derive(Debug, Clone)]
pub struct Topics {
    prefix: String,
}

impl Topics {
    /// Under `prefix`.
    pub fn new(prefix: &str) -> Topics {
        Topics {
            prefix: prefix.to_string(),
        }
    }
    fn n(&self, topic: &str) -> String {
        services::service_name(&self.prefix, topic)
    }
    /// Ground truth.
    pub fn ground_truth(&self) -> String {
        self.n(services::GROUND_TRUTH)
    }
    /// The ego's sensor lists from shard `i`.
    pub fn ego_tracks(&self, i: u32) -> String {
        services::shard_service_name(&self.prefix, services::EGO_TRACKS, i)
    }
    /// Labels of the ego's lists from shard `i`.
    pub fn ego_labels(&self, i: u32) -> String {
        self.n(&format!("{}/ego/{i}", services::TRUTH_LABELS))
    }
    /// CAV views from shard `i`.
    pub fn cav_views(&self, i: u32) -> String {
        services::shard_service_name(&self.prefix, services::CAV_VIEWS, i)
    }
    /// Labels of the CAV views from shard `i`.
    pub fn view_labels(&self, i: u32) -> String {
        self.n(&format!("{}/views/{i}", services::TRUTH_LABELS))
    }
    /// CPMs delivered to the ego.
    pub fn cpms(&self) -> String {
        self.n(services::DELIVERED_CPMS)
    }
    /// Labels of the delivered CPMs.
    pub fn cpm_labels(&self) -> String {
        self.n(&format!("{}/cpms", services::TRUTH_LABELS))
    }
    /// GNSS fixes.
    pub fn gnss(&self) -> String {
        self.n(services::GNSS)
    }
    /// Link reports.
    pub fn links(&self) -> String {
        self.n(services::LINKS)
    }
    /// The ego's fused list.
    pub fn fused(&self) -> String {
        self.n(services::FUSED)
    }
    /// Completion markers of `stage` (shard `i` for sensing).
    pub fn done(&self, stage: Stage, shard: u32) -> String {
        match stage {
            Stage::Sensing => self.n(&format!("{}/sensing/{shard}", services::DONE)),
            s => self.n(&format!("{}/{}", services::DONE, s.name())),
        }
    }
    /// The launcher's stop requests.
    pub fn control(&self) -> String {
        self.n(&format!("{}/control", services::DONE))
    }
    /// The wake-up service of the process `name` (`world`, `sensing-<i>`,
    /// `channel`, `fusion`, `eval`; docs/transport.md, "wake-ups").
    pub fn wake(&self, process: &str) -> String {
        self.n(&format!("wake/{process}"))
    }
}

/// The processes of a run with `shards` sensing shards.
pub fn processes(shards: u32) -> Vec<String> {
    let mut v = vec!["world".to_string()];
    v.extend((0..shards).map(|i| format!("sensing-{i}")));
    v.extend(["channel", "fusion", "eval"].map(String::from));
    v
}

/// The processes `stage` wakes after each tick: those that read its
/// outputs and wait for its marker (the world: the frame itself).
pub fn consumers(stage: Stage, shards: u32) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    match stage {
        Stage::World => {
            v.extend((0..shards).map(|i| format!("sensing-{i}")));
            v.extend(["channel", "eval"].map(String::from));
        }
        Stage::Sensing => v.extend(["channel", "fusion", "eval"].map(String::from)),
        Stage::Channel => v.extend(["fusion", "eval"].map(String::from)),
        Stage::Fusion => v.push("eval".into()),
        Stage::Eval => v.push("world".into()),
    }
    v
}

/// Opens `name` for `T` with the one table of limits.
pub fn open<T: Message>(ep: &Endpoint, name: &str) -> Result<Service<T>, TransportError> {
    ep.service::<T>(name, &service_limits(ep.run(), name))
}

/// Every service of a run with `shards` sensing shards, opened (created)
/// and held: the launcher creates them before any child starts and keeps
/// this for the whole run, so stages never race to create a service and the
/// limits are the table's.
pub struct Topology {
    _gt: Service<GroundTruthFrame>,
    _lists: Vec<Service<TrackList>>,
    _labels: Vec<Service<TruthLabels>>,
    _cpms: Service<Cpm>,
    _gnss: Service<GnssFixes>,
    _links: Service<LinkReport>,
    _fused: Service<FusedList>,
    _done: Vec<Service<TickDone>>,
    wakes: Vec<WakeService>,
    names: Vec<String>,
}

impl core::fmt::Debug for Topology {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Topology")
            .field("services", &self.names)
            .finish()
    }
}

impl Topology {
    /// Creates every service of the run.
    pub fn create(ep: &Endpoint, shards: u32) -> Result<Topology, TransportError> {
        let t = Topics::new(&ep.run().prefix);
        let mut names = Vec::new();
        let mut lists = Vec::new();
        let mut labels = Vec::new();
        let mut done = Vec::new();
        for i in 0..shards {
            for n in [t.ego_tracks(i), t.cav_views(i)] {
                lists.push(open::<TrackList>(ep, &n)?);
                names.push(n);
            }
            for n in [t.ego_labels(i), t.view_labels(i)] {
                labels.push(open::<TruthLabels>(ep, &n)?);
                names.push(n);
            }
            let n = t.done(Stage::Sensing, i);
            done.push(open::<TickDone>(ep, &n)?);
            names.push(n);
        }
        labels.push(open::<TruthLabels>(ep, &t.cpm_labels())?);
        for s in [Stage::Channel, Stage::Fusion, Stage::Eval] {
            done.push(open::<TickDone>(ep, &t.done(s, 0))?);
            names.push(t.done(s, 0));
        }
        done.push(open::<TickDone>(ep, &t.control())?);
        names.extend([
            t.ground_truth(),
            t.cpm_labels(),
            t.cpms(),
            t.gnss(),
            t.links(),
            t.fused(),
            t.control(),
        ]);
        let mut wakes = Vec::new();
        for p in processes(shards) {
            let n = t.wake(&p);
            wakes.push(ep.wake(&n, &wake_limits())?);
            names.push(n);
        }
        Ok(Topology {
            wakes,
            _gt: open(ep, &t.ground_truth())?,
            _lists: lists,
            _labels: labels,
            _cpms: open(ep, &t.cpms())?,
            _gnss: open(ep, &t.gnss())?,
            _links: open(ep, &t.links())?,
            _fused: open(ep, &t.fused())?,
            _done: done,
            names,
        })
    }

    /// Wakes every process of the run (after a stop request on the control
    /// topic). Returns the number of processes that could not be woken.
    pub fn wake_all(&self) -> usize {
        self.wakes
            .iter()
            .filter(|w| w.notifier().and_then(|n| n.notify()).is_err())
            .count()
    }

    /// The service names, for logs and docs.
    pub fn names(&self) -> &[String] {
        &self.names
    }
}
