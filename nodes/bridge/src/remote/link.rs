//! `dem-bridge link --worker NAME --run RUN`: the orchestrator's end of a remote worker. It
//! serves the iceoryx2 job service `/dem/<run>/jobs` like a local simulator and carries every
//! job over DDS to the worker `NAME` (`dem-bridge worker`), with the servo given at start.
//!
//! * Start: pings `rq/dem/<name>/jobsRequest` until the worker answers and its heartbeat
//!   arrives; after `--connect-s` it exits with [`LINK_UNREACHABLE`] (the orchestrator keeps
//!   the worker out of the pool and tries again later). The iceoryx2 job server exists only
//!   once the worker answers.
//! * A job: the input files of the spec are hashed and offered on `checkpoints` by digest (the
//!   worker fetches what its cache lacks); the spec goes unchanged; the output files listed in
//!   the reply are fetched from `results`, verified and written atomically where the spec
//!   names them; then the result is answered on iceoryx2.
//! * Liveliness: no heartbeat for `--deadline-s`, or a reply saying the remote simulator died:
//!   the link exits with [`LINK_LOST`], which the orchestrator sees as a dead simulator (the
//!   job is re-queued). A reply whose job id is not the job in hand (a late answer to an
//!   attempt given up) is discarded and counted.
//! * A `shutdown` job is answered here and ends the link; the remote worker stays up for the
//!   next campaign.

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, anyhow, bail};
use dem_bus::jobs::{Job, PathRole};
use dem_msgs::{Header, JobStatus, wire};
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use ros2_client::{Client, Publisher, Server, Subscription};

use super::{
    CHECKPOINTS, ChunkReply, ChunkRequest, Dds, FileRef, HEARTBEAT, INLINE_MAX, KIND_CANCEL,
    KIND_PING, RESULTS, WorkReply, WorkRequest, chunk_reply, fetch, write_atomic,
};
pub use dem_orchestrator::worker::{LINK_LOST, LINK_UNREACHABLE};

/// Settings of a link.
#[derive(Debug, Clone)]
pub struct LinkConfig {
    /// The remote worker's name.
    pub worker: String,
    /// The iceoryx2 run id whose job service the link serves.
    pub run: String,
    /// DDS domain.
    pub domain_id: u16,
    /// No heartbeat for this long: the worker is lost.
    pub deadline: Duration,
    /// Longest wait for the worker at start.
    pub connect: Duration,
    /// The servo of every job (JSON, [`WorkRequest::servo`]).
    pub servo: String,
    /// Stop when the parent process exits.
    pub exit_with_parent: bool,
    /// Ask the worker for its simulator's topics ([`super::TELEMETRY`]) and publish them on
    /// the iceoryx2 topics of `run` (for the orchestrator's recorder).
    pub telemetry: bool,
}

/// Why the link ends without a signal.
#[derive(Debug, thiserror::Error)]
pub enum LinkEnd {
    /// The worker did not answer at start.
    #[error("remote worker {0} did not answer within {1:.1} s")]
    Unreachable(String, f64),
    /// The worker was lost (heartbeat deadline, or its simulator died during a job).
    #[error("remote worker {0} lost: {1}")]
    Lost(String, String),
}

/// Heartbeats and the `checkpoints` service, kept going while the link waits.
struct Background {
    worker: String,
    checkpoints: Server<ChunkRequest, ChunkReply>,
    heartbeat: Subscription<wire::JobProgress>,
    last_beat: Option<Instant>,
    /// The job id the worker's last heartbeat named as running.
    remote_running: u64,
    deadline: Duration,
    /// The inputs of the job in hand, by digest.
    offered: HashMap<String, Arc<Vec<u8>>>,
    chunks_out: u64,
    /// The DDS job id of the job in hand (0: none).
    in_hand: u64,
    /// The link's own heartbeat, which the worker watches.
    beat: Publisher<wire::JobProgress>,
    last_own_beat: Option<Instant>,
    beat_sequence: u64,
    /// Run id, named in the link's heartbeat.
    run: String,
    /// The remote simulator's topics, when asked for.
    telemetry: Option<Telemetry>,
}

/// The remote simulator's topics: DDS readers, and iceoryx2 publishers on the link's run
/// (made when the link starts serving).
struct Telemetry {
    cell_state: Subscription<wire::CellState>,
    events: Subscription<wire::Event>,
    job_progress: Subscription<wire::JobProgress>,
    publishers: Option<TelemetryPublishers>,
    counts: TelemetryCounts,
}

struct TelemetryPublishers {
    cell_state: IoxPublisher<dem_bus::ports::Svc, dem_msgs::CellState, ()>,
    events: IoxPublisher<dem_bus::ports::Svc, dem_msgs::Event, ()>,
    job_progress: IoxPublisher<dem_bus::ports::Svc, dem_msgs::JobProgress, ()>,
}

/// Remote messages published on the link's run, per topic, and those refused (invalid).
#[derive(Debug, Default, Clone, serde::Serialize)]
pub struct TelemetryCounts {
    /// `cell_state` messages published.
    pub cell_state: u64,
    /// `events` published.
    pub events: u64,
    /// `job_progress` messages published.
    pub job_progress: u64,
    /// Messages refused (their `validate()` failed) or not published.
    pub dropped: u64,
}

/// Takes every sample of `sub`, converts it (which validates it) and publishes it on `publisher`
/// (if there is one yet); returns how many were published, and counts the rest in `dropped`.
fn relay<W, T>(
    sub: &Subscription<W>,
    publisher: Option<&IoxPublisher<dem_bus::ports::Svc, T, ()>>,
    dropped: &mut u64,
) -> u64
where
    W: serde::de::DeserializeOwned + 'static,
    T: TryFrom<W> + std::fmt::Debug + Copy + iceoryx2::prelude::ZeroCopySend + 'static,
{
    let mut sent = 0;
    loop {
        let w = match sub.take() {
            Ok(Some((w, _))) => w,
            Ok(None) => break,
            Err(e) => {
                *dropped += 1;
                eprintln!("dem-bridge link: reading a remote topic: {e:?}");
                break;
            }
        };
        match (T::try_from(w), publisher) {
            (Ok(m), Some(p)) => match p.send_copy(m) {
                Ok(_) => sent += 1,
                Err(_) => *dropped += 1,
            },
            _ => *dropped += 1,
        }
    }
    sent
}

impl Telemetry {
    fn tick(&mut self) {
        let p = self.publishers.as_ref();
        let c = &mut self.counts;
        c.cell_state += relay(&self.cell_state, p.map(|p| &p.cell_state), &mut c.dropped);
        c.events += relay(&self.events, p.map(|p| &p.events), &mut c.dropped);
        c.job_progress += relay(
            &self.job_progress,
            p.map(|p| &p.job_progress),
            &mut c.dropped,
        );
    }
}

impl Background {
    fn tick(&mut self) -> Result<()> {
        if let Some(t) = &mut self.telemetry {
            t.tick();
        }
        if self.last_own_beat.is_none_or(|t| t.elapsed() >= HEARTBEAT) {
            self.last_own_beat = Some(Instant::now());
            self.beat_sequence += 1;
            let m = wire::JobProgress {
                job_id: self.in_hand,
                header: wire::Header {
                    stamp_ns: Header::now(0, 0.0).stamp_ns,
                    step: self.beat_sequence,
                    time: 0.0,
                },
                fraction: 0.0,
                steps_done: 0,
                message: format!("link of run {}", self.run),
            };
            if let Err(e) = self.beat.publish(m) {
                eprintln!("dem-bridge link: heartbeat: {e:?}");
            }
        }
        loop {
            match self.heartbeat.take() {
                Ok(Some((m, _))) => {
                    self.last_beat = Some(Instant::now());
                    self.remote_running = m.job_id;
                }
                Ok(None) => break,
                Err(e) => {
                    eprintln!("dem-bridge link: reading a heartbeat: {e:?}");
                    break;
                }
            }
        }
        while let Some((id, req)) = self
            .checkpoints
            .receive_request()
            .map_err(|e| anyhow!("receiving a checkpoints request: {e:?}"))?
        {
            self.chunks_out += 1;
            let r = chunk_reply(&req, &self.offered);
            if let Err(e) = self.checkpoints.send_response(id, r) {
                eprintln!("dem-bridge link: answering a checkpoints request: {e:?}");
            }
        }
        if let Some(t) = self.last_beat
            && t.elapsed() > self.deadline
        {
            return Err(LinkEnd::Lost(
                self.worker.clone(),
                if self.in_hand == 0 {
                    format!(
                        "no heartbeat for {:.1} s (deadline {:.1} s), no job in hand",
                        t.elapsed().as_secs_f64(),
                        self.deadline.as_secs_f64()
                    )
                } else {
                    format!(
                        "no heartbeat for {:.1} s (deadline {:.1} s); job {} given up",
                        t.elapsed().as_secs_f64(),
                        self.deadline.as_secs_f64(),
                        self.in_hand
                    )
                },
            )
            .into());
        }
        Ok(())
    }
}

/// A link's DDS side.
pub struct Link {
    cfg: LinkConfig,
    jobs: Client<WorkRequest, WorkReply>,
    results: Client<ChunkRequest, ChunkReply>,
    bg: Background,
    /// What the link has done (printed as its summary when it ends).
    pub counters: LinkCounters,
    last_id: u64,
    /// The job ids this link sent (pings and jobs), newest last, at most [`SENT_KEPT`].
    sent: VecDeque<u64>,
    _dds: Dds,
}

/// How many of its own job ids a link remembers, to tell a repeated answer from a late one.
const SENT_KEPT: usize = 4096;

/// Counters of a link, printed as one JSON line (`dem-bridge link: summary {...}`) when it
/// ends, however it ends.
#[derive(Debug, Default, Clone, serde::Serialize)]
pub struct LinkCounters {
    /// Jobs answered by the worker and passed on to the orchestrator.
    pub jobs: u64,
    /// Replies for job ids this link never sent: late answers to attempts of an earlier link
    /// (one that lost the worker), discarded and never passed on.
    pub late_replies_discarded: u64,
    /// Replies for ids this link sent but no longer waits for (an answer repeated after a
    /// resend, a ping answered twice), discarded.
    pub repeats_discarded: u64,
    /// Chunks of input files served on `checkpoints`.
    pub chunks_served: u64,
    /// The remote simulator's messages published on the link's run (with `--telemetry`).
    pub telemetry: Option<TelemetryCounts>,
}

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

impl Link {
    /// Opens the DDS side (nothing is sent yet).
    pub fn new(cfg: LinkConfig) -> Result<Link> {
        let ns = format!("{}/{}", dem_msgs::NAMESPACE, cfg.run);
        let mut dds = Dds::new(cfg.domain_id, &ns, "dem_link")?;
        let jobs = dds.job_client(&cfg.worker)?;
        let results = dds.chunk_client(&cfg.worker, RESULTS)?;
        let checkpoints = dds.chunk_server(&cfg.worker, CHECKPOINTS)?;
        let topic = dds.progress_topic(&cfg.worker)?;
        let heartbeat = dds
            .node
            .create_subscription::<wire::JobProgress>(&topic, None)
            .map_err(|e| anyhow!("creating the heartbeat reader: {e:?}"))?;
        let beat_topic = dds.link_heartbeat_topic(&cfg.worker)?;
        let beat = dds
            .node
            .create_publisher::<wire::JobProgress>(&beat_topic, None)
            .map_err(|e| anyhow!("creating the link's heartbeat writer: {e:?}"))?;
        let telemetry = if cfg.telemetry {
            let mut topics = Vec::new();
            for (name, ty) in super::TELEMETRY {
                topics.push(dds.telemetry_topic(&cfg.worker, name, ty)?);
            }
            let reader_err = |e| anyhow!("creating a reader of the remote topics: {e:?}");
            Some(Telemetry {
                cell_state: dds
                    .node
                    .create_subscription(&topics[0], None)
                    .map_err(reader_err)?,
                events: dds
                    .node
                    .create_subscription(&topics[1], None)
                    .map_err(reader_err)?,
                job_progress: dds
                    .node
                    .create_subscription(&topics[2], None)
                    .map_err(reader_err)?,
                publishers: None,
                counts: TelemetryCounts::default(),
            })
        } else {
            None
        };
        let bg = Background {
            worker: cfg.worker.clone(),
            checkpoints,
            heartbeat,
            last_beat: None,
            remote_running: 0,
            deadline: cfg.deadline,
            offered: HashMap::new(),
            chunks_out: 0,
            in_hand: 0,
            beat,
            last_own_beat: None,
            beat_sequence: 0,
            run: cfg.run.clone(),
            telemetry,
        };
        Ok(Link {
            cfg,
            jobs,
            results,
            bg,
            counters: LinkCounters::default(),
            last_id: 0,
            sent: VecDeque::new(),
            _dds: dds,
        })
    }

    fn next_id(&mut self) -> u64 {
        self.last_id = now_ns().max(self.last_id + 1);
        if self.sent.len() >= SENT_KEPT {
            self.sent.pop_front();
        }
        self.sent.push_back(self.last_id);
        self.last_id
    }

    /// The counters, with the chunks served so far.
    pub fn summary(&self) -> LinkCounters {
        LinkCounters {
            chunks_served: self.bg.chunks_out,
            telemetry: self.bg.telemetry.as_ref().map(|t| t.counts.clone()),
            ..self.counters.clone()
        }
    }

    /// Reads every job reply that has arrived. The last reply whose id is in `wanted` is
    /// returned; every other one is discarded, counted and logged: a reply for an id this link
    /// never sent is a late answer to an earlier link's attempt, one for an id it sent is a
    /// repeat.
    fn take_replies(&mut self, wanted: &[u64]) -> Result<Option<WorkReply>> {
        let mut got = None;
        while let Some((_, r)) = self
            .jobs
            .receive_response()
            .map_err(|e| anyhow!("receiving a job reply: {e:?}"))?
        {
            if wanted.contains(&r.job_id) {
                got = Some(r);
                continue;
            }
            let hand = match self.bg.in_hand {
                0 => "no job in hand".to_string(),
                id => format!("the job in hand is {id}"),
            };
            if self.sent.contains(&r.job_id) {
                self.counters.repeats_discarded += 1;
                eprintln!(
                    "dem-bridge link: discarded a repeated reply for job {} ({hand})",
                    r.job_id
                );
            } else {
                self.counters.late_replies_discarded += 1;
                eprintln!(
                    "dem-bridge link: discarded a late reply for job {} (status {}, not sent by \
                     this link; {hand}): {}",
                    r.job_id,
                    r.status,
                    r.detail.chars().take(120).collect::<String>()
                );
            }
        }
        Ok(got)
    }

    /// Pings the worker until it answers and its heartbeat arrives; the round trip of the
    /// answering ping.
    pub fn connect(&mut self, stop: &AtomicBool) -> Result<Duration> {
        let t0 = Instant::now();
        let mut sent: Option<(u64, Instant)> = None;
        let mut pings: Vec<u64> = Vec::new();
        let mut answered: Option<Duration> = None;
        while t0.elapsed() < self.cfg.connect {
            if stop.load(Ordering::Relaxed) {
                bail!("stopped by a signal");
            }
            self.bg.tick()?;
            if let Some(rtt) = answered
                && self.bg.last_beat.is_some()
            {
                self.cancel_earlier(stop)?;
                return Ok(rtt);
            }
            if answered.is_none()
                && sent.is_none_or(|(_, t)| t.elapsed() > Duration::from_millis(300))
            {
                let id = self.next_id();
                self.send(id, KIND_PING, "", Vec::new())?;
                sent = Some((id, Instant::now()));
                pings.push(id);
            }
            if self.take_replies(&pings)?.is_some()
                && let Some((_, t)) = sent
                && answered.is_none()
            {
                answered = Some(t.elapsed());
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        Err(LinkEnd::Unreachable(self.cfg.worker.clone(), self.cfg.connect.as_secs_f64()).into())
    }

    /// A new link has no job in flight, so any job on the worker belongs to an earlier link
    /// that is gone: it is cancelled ([`KIND_CANCEL`] with id 0) before the link serves.
    fn cancel_earlier(&mut self, stop: &AtomicBool) -> Result<()> {
        let id = self.next_id();
        let spec = super::cancel_spec(0, "a new link started");
        self.send(id, KIND_CANCEL, &spec, Vec::new())?;
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            if stop.load(Ordering::Relaxed) {
                bail!("stopped by a signal");
            }
            self.bg.tick()?;
            if let Some(r) = self.take_replies(&[id])? {
                if r.detail.contains("[]") {
                    eprintln!("dem-bridge link: nothing of an earlier link on the worker");
                } else {
                    eprintln!(
                        "dem-bridge link: the worker cancelled the jobs of an earlier link: {}",
                        r.detail
                    );
                }
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        eprintln!("dem-bridge link: the cancel of earlier jobs was not answered within 5 s");
        Ok(())
    }

    /// Asks the worker to stop job `id` (best effort: the link is giving it up).
    fn cancel(&mut self, id: u64, why: &str) {
        let cid = self.next_id();
        let out = self
            .jobs
            .send_request(WorkRequest {
                job_id: cid,
                kind: KIND_CANCEL,
                spec: super::cancel_spec(id, why),
                spec_file: Vec::new(),
                servo: String::new(),
                inputs: Vec::new(),
                telemetry: false,
            })
            .map(|_| ());
        match out {
            Ok(()) => eprintln!("dem-bridge link: asked the worker to cancel job {id} ({cid})"),
            Err(e) => eprintln!("dem-bridge link: cancelling job {id}: {e:?}"),
        }
    }

    fn send(&mut self, job_id: u64, kind: u32, spec: &str, inputs: Vec<FileRef>) -> Result<()> {
        // a long spec travels as a file (every sample of a service must fit one datagram)
        let (inline, spec_file) = if spec.len() > INLINE_MAX {
            let bytes = spec.as_bytes().to_vec();
            let digest = super::digest(&bytes);
            let f = FileRef {
                path: "<spec>".into(),
                digest: digest.clone(),
                len: bytes.len() as u64,
            };
            self.bg.offered.insert(digest, Arc::new(bytes));
            (String::new(), vec![f])
        } else {
            (spec.to_string(), Vec::new())
        };
        self.jobs
            .send_request(WorkRequest {
                job_id,
                kind,
                spec: inline,
                spec_file,
                servo: self.cfg.servo.clone(),
                inputs,
                telemetry: self.cfg.telemetry && kind != KIND_PING && kind != KIND_CANCEL,
            })
            .map(|_| ())
            .map_err(|e| anyhow!("sending job {job_id} to {}: {e:?}", self.cfg.worker))
    }

    /// One ping's round trip (a job that the worker answers at once).
    pub fn ping(&mut self, timeout: Duration) -> Result<Duration> {
        let id = self.next_id();
        let t0 = Instant::now();
        self.send(id, KIND_PING, "", Vec::new())?;
        while t0.elapsed() < timeout {
            if self.take_replies(&[id])?.is_some() {
                return Ok(t0.elapsed());
            }
            self.bg.tick()?;
            std::thread::yield_now();
        }
        bail!("ping not answered within {:.1} s", timeout.as_secs_f64())
    }

    /// Runs one job on the worker: inputs offered by digest, the spec sent, the reply awaited
    /// (resent while the worker's heartbeat does not name it), the outputs fetched and written
    /// where the spec names them. Returns the status and the detail.
    /// `label` names the job in the log (the orchestrator's iceoryx2 job id).
    pub fn run_job(
        &mut self,
        job: &Job,
        label: u64,
        stop: &AtomicBool,
    ) -> Result<(JobStatus, String)> {
        let out = self.run_job_inner(job, label, stop);
        if let Err(e) = &out
            && (e.is::<LinkEnd>() || stop.load(Ordering::Relaxed))
            && self.bg.in_hand != 0
        {
            // given up: the worker should not run on (it also cancels by itself when it
            // hears no link)
            self.cancel(self.bg.in_hand, "the link gave the job up");
        }
        self.bg.in_hand = 0;
        if out.is_ok() {
            self.counters.jobs += 1;
        }
        out
    }

    fn run_job_inner(
        &mut self,
        job: &Job,
        label: u64,
        stop: &AtomicBool,
    ) -> Result<(JobStatus, String)> {
        let spec = job.to_spec()?;
        let mut inputs = Vec::new();
        self.bg.offered.clear();
        for (role, path) in job.paths() {
            if role == PathRole::Input {
                let bytes = std::fs::read(&path)
                    .with_context(|| format!("reading input {}", path.display()))?;
                let digest = super::digest(&bytes);
                inputs.push(FileRef {
                    path: path.display().to_string(),
                    digest: digest.clone(),
                    len: bytes.len() as u64,
                });
                self.bg.offered.insert(digest, Arc::new(bytes));
            }
        }
        let id = self.next_id();
        self.bg.in_hand = id;
        eprintln!(
            "dem-bridge link: job {label} ({:?}, kind {}) sent to {} as job {id}",
            job.kind(),
            job.kind().code(),
            self.cfg.worker
        );
        self.send(id, job.kind().code(), &spec, inputs.clone())?;
        let mut sent = Instant::now();
        let reply = loop {
            if stop.load(Ordering::Relaxed) {
                bail!("stopped by a signal");
            }
            self.bg.tick()?;
            // anything else is a late answer to an attempt given up, or a repeat
            if let Some(r) = self.take_replies(&[id])? {
                break r;
            }
            // the worker names the job it runs in its heartbeat: a request it has not seen
            // after a while is sent again (the worker ignores a duplicate)
            if self.bg.remote_running != id && sent.elapsed() > Duration::from_secs(2) {
                self.send(id, job.kind().code(), &spec, inputs.clone())?;
                sent = Instant::now();
            }
            std::thread::sleep(Duration::from_millis(1));
        };
        if reply.worker_died {
            return Err(LinkEnd::Lost(self.cfg.worker.clone(), reply.detail).into());
        }
        let status = JobStatus::try_from(reply.status)
            .map_err(|e| anyhow!("reply of job {id}: status: {e}"))?;
        let detail = match reply.detail_file.first() {
            None => reply.detail.clone(),
            Some(f) => {
                let bg = &mut self.bg;
                let bytes = fetch(&self.results, f, Duration::from_secs(60), &mut || bg.tick())?;
                String::from_utf8(bytes).context("the reply's detail is not UTF-8")?
            }
        };
        for f in &reply.outputs {
            let bytes = {
                let bg = &mut self.bg;
                fetch(
                    &self.results,
                    f,
                    Duration::from_secs(60 + f.len / 100_000),
                    &mut || bg.tick(),
                )?
            };
            write_atomic(&PathBuf::from(&f.path), &bytes)?;
        }
        Ok((status, detail))
    }
}

/// Runs a link until its worker is lost, a `shutdown` job, or SIGINT/SIGTERM. The error of a
/// lost or unreachable worker is a [`LinkEnd`]. However it ends, the link prints its counters
/// ([`LinkCounters`]) as `dem-bridge link: summary {...}`.
pub fn run(cfg: LinkConfig) -> Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed))
            .context("installing the SIGINT/SIGTERM handler")?;
    }
    if cfg.exit_with_parent {
        dem_bus::parent::stop_when_parent_exits(Arc::clone(&stop), "dem-bridge link");
    }
    let mut link = Link::new(cfg)?;
    let out = serve(&mut link, &stop);
    let end = match &out {
        Ok(()) => "ended",
        Err(e) => match e.downcast_ref::<LinkEnd>() {
            Some(LinkEnd::Lost(..)) => "lost",
            Some(LinkEnd::Unreachable(..)) => "unreachable",
            None => "error",
        },
    };
    let mut summary = serde_json::to_value(link.summary()).unwrap_or_default();
    summary["end"] = end.into();
    summary["worker"] = link.cfg.worker.clone().into();
    eprintln!("dem-bridge link: summary {summary}");
    out
}

fn serve(link: &mut Link, stop: &AtomicBool) -> Result<()> {
    let run = link.cfg.run.clone();
    let rtt = link.connect(stop)?;
    eprintln!(
        "dem-bridge link: worker {} answers (ping {:.3} ms); serving /dem/{run}/jobs",
        link.cfg.worker,
        rtt.as_secs_f64() * 1e3
    );
    let iox = dem_bus::ports::node(&format!("dem_link_{run}"))?;
    let server = dem_bus::jobs::service(&iox, &run)?
        .server_builder()
        .create()
        .context("creating the job server")?;
    let answered = dem_bus::jobs::answered(&iox, &run)?
        .notifier_builder()
        .create()
        .context("creating the job answer notifier")?;
    if let Some(t) = &mut link.bg.telemetry {
        let publisher = |topic: &str| format!("creating the {topic} publisher of /dem/{run}");
        t.publishers = Some(TelemetryPublishers {
            cell_state: dem_bus::ports::pubsub::<dem_msgs::CellState>(
                &iox,
                &run,
                dem_msgs::topics::CELL_STATE,
            )?
            .publisher_builder()
            .create()
            .with_context(|| publisher("cell_state"))?,
            events: dem_bus::ports::pubsub::<dem_msgs::Event>(
                &iox,
                &run,
                dem_msgs::topics::EVENTS,
            )?
            .publisher_builder()
            .create()
            .with_context(|| publisher("events"))?,
            job_progress: dem_bus::ports::pubsub::<dem_msgs::JobProgress>(
                &iox,
                &run,
                dem_msgs::topics::JOB_PROGRESS,
            )?
            .publisher_builder()
            .create()
            .with_context(|| publisher("job_progress"))?,
        });
        eprintln!(
            "dem-bridge link: the remote simulator's cell_state, events and job_progress are \
             published on /dem/{run}"
        );
    }
    loop {
        if stop.load(Ordering::Relaxed) {
            eprintln!("dem-bridge link: stopped by signal");
            return Ok(());
        }
        link.bg.tick()?;
        // a late reply that arrives while no job is in hand is discarded at once
        link.take_replies(&[])?;
        let active = match server.receive() {
            Ok(Some(a)) => a,
            Ok(None) => {
                std::thread::sleep(Duration::from_millis(2));
                continue;
            }
            Err(e) => {
                eprintln!("dem-bridge link: receiving a job: {e}");
                std::thread::sleep(Duration::from_millis(50));
                continue;
            }
        };
        let request = *active.payload();
        let t0 = Instant::now();
        let (status, detail, exit) = match Job::from_request(&request) {
            Err(e) => (JobStatus::Rejected, e.to_string(), false),
            Ok(Job::Shutdown) => (
                JobStatus::Ok,
                serde_json::json!({ "shutdown": true }).to_string(),
                true,
            ),
            Ok(job) => match link.run_job(&job, request.job_id, stop) {
                Ok((s, d)) => (s, d, false),
                // lost: exit without an answer, which the orchestrator sees as a death
                Err(e) if e.is::<LinkEnd>() => return Err(e),
                Err(e) if stop.load(Ordering::Relaxed) => return Err(e),
                Err(e) => (JobStatus::Failed, format!("{e:#}"), false),
            },
        };
        let result = dem_bus::jobs::result(request.job_id, Header::now(0, 0.0), status, &detail);
        if let Err(e) = active.send_copy(result) {
            eprintln!("dem-bridge link: answering job {}: {e}", request.job_id);
        }
        drop(active);
        // wake the client (best effort: it also looks every dem_bus::jobs::ANSWER_CHECK)
        if let Err(e) = answered.notify() {
            eprintln!(
                "dem-bridge link: notifying the answer of job {}: {e}",
                request.job_id
            );
        }
        eprintln!(
            "dem-bridge link: job {} ({:?}) {:?} in {:.3} s",
            request.job_id,
            request.kind(),
            status,
            t0.elapsed().as_secs_f64()
        );
        if exit {
            eprintln!("dem-bridge link: shutdown");
            return Ok(());
        }
    }
}
