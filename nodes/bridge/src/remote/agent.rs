//! `dem-bridge worker --name NAME`: a remote sim worker. It serves the ROS 2 service
//! `/dem/<name>/jobs` and runs each job on its own `dem-sim --serve` + `dem-servo` (started and
//! supervised by the orchestrator's [`Worker`], in lock step over local shared memory).
//!
//! A job's input files are taken from the cache (`<cache>/blobs/<sha256>`) or fetched in
//! chunks from the link's `checkpoints` service and verified first; its outputs are written to
//! a scratch directory, moved into the cache by digest and served on `results`. Paths in the
//! result detail are given back as the spec named them. The heartbeat (`job_progress`, every
//! 200 ms) carries the running job's id and the simulator's progress; pings and heartbeats go
//! on while a job runs (the job runs in a thread of its own).
//!
//! A running job is cancelled (interrupted, its simulator and servo stopped and started
//! again) on a [`KIND_CANCEL`] request, which a link sends when it starts (anything then on the
//! worker belongs to a link that is gone) or gives a job up, and when no link has been heard
//! (`link_heartbeat` or a request) for [`AgentConfig::link_deadline`]: a worker cut off from
//! its link does not run on with a job nobody waits for.

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, anyhow};
use dem_bus::jobs::{Job, PathRole};
use dem_msgs::{JobStatus, wire};
use dem_orchestrator::worker::{Answer, JobError, ServoArgs, Worker};
use ros2_client::{Client, Publisher, RmwRequestId, Server, Subscription};

use super::{
    CHECKPOINTS, ChunkReply, ChunkRequest, Dds, FileRef, HEARTBEAT, INLINE_MAX, KIND_CANCEL,
    KIND_PING, RESULTS, WorkReply, WorkRequest, chunk_reply, fetch, parse_cancel, parse_servo,
    write_atomic,
};

/// Settings of a remote worker.
#[derive(Debug, Clone)]
pub struct AgentConfig {
    /// The worker's name (a ROS 2 name token).
    pub name: String,
    /// DDS domain.
    pub domain_id: u16,
    /// Cache of files by digest, scratch space and logs.
    pub cache: PathBuf,
    /// Directory of `dem-sim` and `dem-servo`.
    pub bin_dir: PathBuf,
    /// Engine threads of the simulator.
    pub threads: usize,
    /// A job runs and no link has been heard (its heartbeat, `link_heartbeat`) for this long:
    /// the link is lost, and the job is cancelled (its simulator stopped).
    pub link_deadline: Duration,
}

/// What the job thread gives back: the job's outcome and, for a cancelled job, how its
/// simulator was stopped.
struct JobOut {
    out: Result<Answer, JobError>,
    stopped: Option<String>,
}

/// What the DDS side does between polls: heartbeats, pings, queueing jobs, serving results.
struct Background {
    jobs: Server<WorkRequest, WorkReply>,
    results: Server<ChunkRequest, ChunkReply>,
    progress: Publisher<wire::JobProgress>,
    /// Progress of the local simulator (its `job_progress`), forwarded in the heartbeat.
    sim_progress: Option<
        iceoryx2::port::subscriber::Subscriber<dem_bus::ports::Svc, dem_msgs::JobProgress, ()>,
    >,
    last_sim_progress: Option<dem_msgs::JobProgress>,
    last_beat: Option<Instant>,
    sequence: u64,
    /// The job running (0: none).
    running: u64,
    /// The last answer, sent again to a request of the same job id.
    last_reply: Option<WorkReply>,
    queue: VecDeque<(RmwRequestId, WorkRequest)>,
    /// Files served on `results` (the outputs of recent jobs), by digest.
    served: HashMap<String, Arc<Vec<u8>>>,
    counters: Counters,
    /// The heartbeat of the link (whichever link serves this worker).
    link_beat: Subscription<wire::JobProgress>,
    /// When a link was last heard (its heartbeat, or a request).
    last_link: Option<Instant>,
    /// A cancel of the running job asked by a link, with its reason.
    cancel_running: Option<String>,
    /// The simulator's topics forwarded on DDS (made at the first job that asks).
    telemetry: Option<Telemetry>,
    /// Whether the running job asked for them.
    forwarding: bool,
}

/// The simulator's `cell_state` and `events` (iceoryx2 readers) and the DDS writers of the
/// [`super::TELEMETRY`] topics; `job_progress` comes from [`Background::sim_progress`].
struct Telemetry {
    cell_state:
        iceoryx2::port::subscriber::Subscriber<dem_bus::ports::Svc, dem_msgs::CellState, ()>,
    events: iceoryx2::port::subscriber::Subscriber<dem_bus::ports::Svc, dem_msgs::Event, ()>,
    cell_state_out: Publisher<wire::CellState>,
    events_out: Publisher<wire::Event>,
    job_progress_out: Publisher<wire::JobProgress>,
    forwarded: u64,
}

impl Telemetry {
    fn new(
        dds: &mut Dds,
        iox: &iceoryx2::prelude::Node<dem_bus::ports::Svc>,
        name: &str,
        sim_run: &str,
    ) -> Result<Telemetry> {
        let mut topics = Vec::new();
        for (topic, ty) in super::TELEMETRY {
            topics.push(dds.telemetry_topic(name, topic, ty)?);
        }
        let writer_err = |e| anyhow!("creating a writer of the simulator's topics: {e:?}");
        Ok(Telemetry {
            cell_state: dem_bus::ports::pubsub::<dem_msgs::CellState>(
                iox,
                sim_run,
                dem_msgs::topics::CELL_STATE,
            )?
            .subscriber_builder()
            .buffer_size(dem_bus::ports::BUFFER)
            .create()
            .context("subscribing to the simulator's cell_state")?,
            events: dem_bus::ports::pubsub::<dem_msgs::Event>(
                iox,
                sim_run,
                dem_msgs::topics::EVENTS,
            )?
            .subscriber_builder()
            .buffer_size(dem_bus::ports::BUFFER)
            .create()
            .context("subscribing to the simulator's events")?,
            cell_state_out: dds
                .node
                .create_publisher(&topics[0], None)
                .map_err(writer_err)?,
            events_out: dds
                .node
                .create_publisher(&topics[1], None)
                .map_err(writer_err)?,
            job_progress_out: dds
                .node
                .create_publisher(&topics[2], None)
                .map_err(writer_err)?,
            forwarded: 0,
        })
    }

    /// Forwards (or, when `on` is false, drops) what the simulator published.
    fn tick(&mut self, on: bool) {
        while let Ok(Some(s)) = self.cell_state.receive() {
            if on && self.cell_state_out.publish((&*s).into()).is_ok() {
                self.forwarded += 1;
            }
        }
        while let Ok(Some(s)) = self.events.receive() {
            if on && self.events_out.publish((&*s).into()).is_ok() {
                self.forwarded += 1;
            }
        }
    }
}

#[derive(Debug, Default)]
struct Counters {
    jobs: u64,
    pings: u64,
    duplicates: u64,
    cancelled: u64,
    chunks_in: u64,
    chunks_out: u64,
    cache_hits: u64,
}

impl Background {
    fn tick(&mut self) -> Result<()> {
        if let Some(sub) = &self.sim_progress {
            while let Ok(Some(s)) = sub.receive() {
                self.last_sim_progress = Some(*s);
                if self.forwarding
                    && let Some(t) = &mut self.telemetry
                    && t.job_progress_out.publish((&*s).into()).is_ok()
                {
                    t.forwarded += 1;
                }
            }
        }
        if let Some(t) = &mut self.telemetry {
            t.tick(self.forwarding);
        }
        loop {
            match self.link_beat.take() {
                Ok(Some(_)) => self.last_link = Some(Instant::now()),
                Ok(None) => break,
                Err(e) => {
                    eprintln!("dem-bridge worker: reading a link heartbeat: {e:?}");
                    break;
                }
            }
        }
        if self.last_beat.is_none_or(|t| t.elapsed() >= HEARTBEAT) {
            self.last_beat = Some(Instant::now());
            self.sequence += 1;
            let (fraction, steps) = match (&self.last_sim_progress, self.running) {
                (Some(p), r) if r != 0 => (p.fraction, p.steps_done),
                _ => (0.0, 0),
            };
            let m = wire::JobProgress {
                job_id: self.running,
                header: wire::Header {
                    stamp_ns: dem_msgs::Header::now(0, 0.0).stamp_ns,
                    step: self.sequence,
                    time: 0.0,
                },
                fraction,
                steps_done: steps,
                message: if self.running == 0 {
                    "idle".into()
                } else {
                    format!("running job {}", self.running)
                },
            };
            if let Err(e) = self.progress.publish(m) {
                eprintln!("dem-bridge worker: heartbeat: {e:?}");
            }
        }
        while let Some((id, req)) = self
            .results
            .receive_request()
            .map_err(|e| anyhow!("receiving a results request: {e:?}"))?
        {
            self.counters.chunks_out += 1;
            let reply = chunk_reply(&req, &self.served);
            if let Err(e) = self.results.send_response(id, reply) {
                eprintln!("dem-bridge worker: answering a results request: {e:?}");
            }
        }
        while let Some((id, req)) = self
            .jobs
            .receive_request()
            .map_err(|e| anyhow!("receiving a job request: {e:?}"))?
        {
            self.last_link = Some(Instant::now());
            if req.kind == KIND_PING {
                self.counters.pings += 1;
                self.answer(id, reply(req.job_id, JobStatus::Ok, "pong"));
            } else if req.kind == KIND_CANCEL {
                let r = self.cancel(&req);
                self.answer(id, r);
            } else if req.job_id == self.running
                || self.queue.iter().any(|(_, q)| q.job_id == req.job_id)
            {
                // a resent request of the job in hand
                self.counters.duplicates += 1;
            } else if let Some(last) = self.last_reply.clone().filter(|r| r.job_id == req.job_id) {
                self.counters.duplicates += 1;
                self.answer(id, last);
            } else {
                self.queue.push_back((id, req));
            }
        }
        Ok(())
    }

    /// A [`KIND_CANCEL`] request: queued jobs it names are answered as cancelled at once; the
    /// running one is stopped by the main loop ([`Background::cancel_running`]).
    fn cancel(&mut self, req: &WorkRequest) -> WorkReply {
        let (target, reason) = match parse_cancel(&req.spec) {
            Ok(c) => c,
            Err(e) => return reply(req.job_id, JobStatus::Rejected, &format!("{e:#}")),
        };
        let mut cancelled = Vec::new();
        let queued = std::mem::take(&mut self.queue);
        for (id, q) in queued {
            if target == 0 || q.job_id == target {
                cancelled.push(q.job_id);
                self.counters.cancelled += 1;
                eprintln!(
                    "dem-bridge worker: queued job {} cancelled ({reason})",
                    q.job_id
                );
                let r = reply(
                    q.job_id,
                    JobStatus::Failed,
                    &format!("cancelled on the worker before it ran: {reason}"),
                );
                self.answer(id, r);
            } else {
                self.queue.push_back((id, q));
            }
        }
        if self.running != 0 && (target == 0 || target == self.running) {
            cancelled.push(self.running);
            self.cancel_running = Some(reason);
        }
        reply(
            req.job_id,
            JobStatus::Ok,
            &serde_json::json!({ "cancelled": cancelled }).to_string(),
        )
    }

    /// A detail longer than [`INLINE_MAX`] moves to a file served on `results`.
    fn pack(&mut self, mut r: WorkReply) -> WorkReply {
        if r.detail.len() > INLINE_MAX {
            let bytes = std::mem::take(&mut r.detail).into_bytes();
            let digest = super::digest(&bytes);
            r.detail_file = vec![FileRef {
                path: String::new(),
                digest: digest.clone(),
                len: bytes.len() as u64,
            }];
            self.served.insert(digest, Arc::new(bytes));
        }
        r
    }

    fn answer(&self, id: RmwRequestId, r: WorkReply) {
        if let Err(e) = self.jobs.send_response(id, r) {
            eprintln!("dem-bridge worker: answering a job: {e:?}");
        }
    }
}

fn reply(job_id: u64, status: JobStatus, detail: &str) -> WorkReply {
    WorkReply {
        job_id,
        status: status.code(),
        detail: detail.to_string(),
        detail_file: Vec::new(),
        outputs: Vec::new(),
        worker_died: false,
    }
}

/// The cache of files by digest.
struct Cache {
    root: PathBuf,
}

impl Cache {
    fn blob(&self, digest: &str) -> PathBuf {
        self.root.join("blobs").join(digest)
    }

    /// The bytes of `digest` if the cache holds them intact.
    fn get(&self, digest: &str) -> Option<Vec<u8>> {
        let bytes = std::fs::read(self.blob(digest)).ok()?;
        (super::digest(&bytes) == digest).then_some(bytes)
    }
}

/// The job thread: the local simulator and servo, driven by the orchestrator's [`Worker`].
fn job_thread(
    cfg: AgentConfig,
    rx: mpsc::Receiver<(Job, ServoArgs, Arc<AtomicBool>)>,
    tx: mpsc::Sender<JobOut>,
    up: mpsc::Sender<Result<()>>,
    stop: Arc<AtomicBool>,
) {
    let logs = cfg.cache.join("logs");
    let mut worker = match Worker::start(&cfg.name, 0, &cfg.bin_dir, &logs, None, cfg.threads) {
        Ok(w) => {
            let _ = up.send(Ok(()));
            w
        }
        Err(e) => {
            let _ = up.send(Err(e));
            return;
        }
    };
    while let Ok((job, servo, cancel)) = rx.recv() {
        let out = worker.run_until(&job, &servo, &cancel);
        let mut stopped = None;
        match &out {
            Err(JobError::WorkerDied { .. }) => {
                if let Err(e) = worker.restart() {
                    eprintln!("dem-bridge worker: restarting the simulator: {e:#}");
                }
            }
            // cancelled (not the worker stopping): the simulator must not run on
            Err(JobError::Interrupted { .. }) if !stop.load(Ordering::Relaxed) => {
                let old = worker.sim_pid();
                let t0 = Instant::now();
                let restarted = worker.restart();
                let text = format!(
                    "simulator pid {} stopped in {:.1} s, {}",
                    old.map_or("-".into(), |p| p.to_string()),
                    t0.elapsed().as_secs_f64(),
                    match (&restarted, worker.sim_pid()) {
                        (Ok(()), Some(p)) => format!("restarted as pid {p}"),
                        (Ok(()), None) => "not restarted".into(),
                        (Err(e), _) => format!("not restarted: {e:#}"),
                    }
                );
                stopped = Some(text);
            }
            _ => {}
        }
        if tx.send(JobOut { out, stopped }).is_err() {
            break;
        }
    }
    worker.shutdown();
}

/// A job prepared for the local simulator: paths mapped to the cache and the scratch space.
struct Prepared {
    job: Job,
    servo: ServoArgs,
    /// (path in the spec, local path) of each output.
    outputs: Vec<(PathBuf, PathBuf)>,
    scratch: PathBuf,
    /// local path -> the spec's path (for the detail).
    renames: Vec<(String, String)>,
}

/// The process id of another live worker of this name on this host (its iceoryx2 node
/// `dem_worker_<name>`): two would drive the same simulator services (`<name>_w0`).
fn running_twin(name: &str) -> Option<i32> {
    use iceoryx2::node::NodeView;
    let node_name = format!("dem_worker_{name}");
    let own = std::process::id() as i32;
    let mut found = None;
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let _ = iceoryx2::prelude::Node::<dem_bus::ports::Svc>::list(
        iceoryx2::config::Config::global_config(),
        |state| {
            if let iceoryx2::prelude::NodeState::Alive(v) = &state
                && let Some(d) = v.details()
                && d.name().as_str() == node_name
                && d.process_id().value() != own
            {
                found = Some(d.process_id().value());
            }
            iceoryx2::prelude::CallbackProgression::Continue
        },
    );
    found
}

/// Runs a remote worker until SIGINT/SIGTERM.
pub fn run(cfg: AgentConfig) -> Result<()> {
    if let Some(pid) = running_twin(&cfg.name) {
        anyhow::bail!(
            "another dem-bridge worker named {} runs on this host (pid {pid}): one per name",
            cfg.name
        );
    }
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed))
            .context("installing the SIGINT/SIGTERM handler")?;
    }
    std::fs::create_dir_all(cfg.cache.join("blobs"))
        .with_context(|| format!("creating the cache {}", cfg.cache.display()))?;
    let cache = Cache {
        root: cfg.cache.clone(),
    };
    let ns = format!("{}/{}", dem_msgs::NAMESPACE, cfg.name);
    let mut dds = Dds::new(cfg.domain_id, &ns, "dem_worker")?;
    let jobs = dds.job_server(&cfg.name)?;
    let results = dds.chunk_server(&cfg.name, RESULTS)?;
    let checkpoints = dds.chunk_client(&cfg.name, CHECKPOINTS)?;
    let link_topic = dds.link_heartbeat_topic(&cfg.name)?;
    let link_beat = dds
        .node
        .create_subscription::<wire::JobProgress>(&link_topic, None)
        .map_err(|e| anyhow!("creating the link heartbeat reader: {e:?}"))?;
    let topic = dds.progress_topic(&cfg.name)?;
    let progress = dds
        .node
        .create_publisher::<wire::JobProgress>(&topic, None)
        .map_err(|e| anyhow!("creating the heartbeat writer: {e:?}"))?;

    // the job thread owns the simulator (iceoryx2 ports stay in the thread that made them)
    let (job_tx, job_rx) = mpsc::channel::<(Job, ServoArgs, Arc<AtomicBool>)>();
    let (out_tx, out_rx) = mpsc::channel::<JobOut>();
    let (up_tx, up_rx) = mpsc::channel();
    let thread = {
        let (cfg, stop) = (cfg.clone(), Arc::clone(&stop));
        std::thread::spawn(move || job_thread(cfg, job_rx, out_tx, up_tx, stop))
    };
    up_rx
        .recv()
        .context("the job thread ended while starting")?
        .context("starting the local simulator's worker")?;
    let iox = dem_bus::ports::node(&format!("dem_worker_{}", cfg.name))?;
    let sim_run = format!("{}_w0", cfg.name);
    let sim_progress = dem_bus::ports::pubsub::<dem_msgs::JobProgress>(
        &iox,
        &sim_run,
        dem_msgs::topics::JOB_PROGRESS,
    )
    .and_then(|s| {
        s.subscriber_builder()
            .buffer_size(dem_bus::ports::BUFFER)
            .create()
            .map_err(Into::into)
    })
    .map_err(|e| eprintln!("dem-bridge worker: no progress of the simulator: {e:#}"))
    .ok();
    let mut bg = Background {
        jobs,
        results,
        progress,
        sim_progress,
        last_sim_progress: None,
        last_beat: None,
        sequence: 0,
        running: 0,
        last_reply: None,
        queue: VecDeque::new(),
        served: HashMap::new(),
        counters: Counters::default(),
        link_beat,
        last_link: None,
        cancel_running: None,
        telemetry: None,
        forwarding: false,
    };
    eprintln!(
        "dem-bridge worker: {} on DDS domain {}: rq/dem/{0}/jobsRequest, rt/dem/{0}/job_progress; \
         simulator run {sim_run}, cache {}; a job is cancelled when no link is heard for {:.1} s",
        cfg.name,
        cfg.domain_id,
        cfg.cache.display(),
        cfg.link_deadline.as_secs_f64()
    );
    eprintln!("dem-bridge worker: ready");
    let mut current: Option<Current> = None;
    let result = loop {
        if stop.load(Ordering::Relaxed) {
            break Ok(());
        }
        if let Err(e) = bg.tick() {
            break Err(e);
        }
        // a cancel asked by a link, or no link heard for the link deadline
        let asked = bg.cancel_running.take();
        if let Some(c) = current.as_mut().filter(|c| c.cancelled.is_none()) {
            let silent = bg.last_link.map_or(Duration::ZERO, |t| t.elapsed());
            let reason = asked.or_else(|| {
                (silent > cfg.link_deadline).then(|| {
                    format!(
                        "no link heard for {:.1} s (link deadline {:.1} s)",
                        silent.as_secs_f64(),
                        cfg.link_deadline.as_secs_f64()
                    )
                })
            });
            if let Some(reason) = reason {
                eprintln!(
                    "dem-bridge worker: cancelling job {} ({reason})",
                    c.req.job_id
                );
                c.cancel.store(true, Ordering::Relaxed);
                c.cancelled = Some(reason);
            }
        }
        if current.is_none()
            && let Some((id, req)) = bg.queue.pop_front()
        {
            bg.counters.jobs += 1;
            bg.running = req.job_id;
            bg.last_link = Some(Instant::now());
            if req.telemetry && bg.telemetry.is_none() {
                match Telemetry::new(&mut dds, &iox, &cfg.name, &sim_run) {
                    Ok(t) => bg.telemetry = Some(t),
                    Err(e) => eprintln!("dem-bridge worker: no telemetry: {e:#}"),
                }
            }
            bg.forwarding = req.telemetry;
            match prepare(&cfg, &cache, &req, &checkpoints, &mut bg) {
                Ok(p) => {
                    let cancel = Arc::new(AtomicBool::new(false));
                    job_tx
                        .send((p.job.clone(), p.servo.clone(), Arc::clone(&cancel)))
                        .context("the job thread has ended")?;
                    eprintln!(
                        "dem-bridge worker: job {} ({}) started",
                        req.job_id, req.kind
                    );
                    current = Some(Current {
                        id,
                        req,
                        prepared: p,
                        t0: Instant::now(),
                        cancel,
                        cancelled: None,
                    });
                }
                Err(e) => {
                    let r = bg.pack(reply(req.job_id, JobStatus::Rejected, &format!("{e:#}")));
                    eprintln!("dem-bridge worker: job {} refused: {e:#}", req.job_id);
                    bg.running = 0;
                    bg.forwarding = false;
                    bg.last_reply = Some(r.clone());
                    bg.answer(id, r);
                }
            }
        }
        if current.is_some() {
            match out_rx.try_recv() {
                Ok(out) => {
                    if let Some(Current {
                        id,
                        req,
                        prepared: p,
                        t0,
                        cancelled,
                        ..
                    }) = current.take()
                    {
                        let r = match (&out.out, cancelled) {
                            (Err(JobError::Interrupted { .. }), Some(reason)) => {
                                bg.counters.cancelled += 1;
                                let how = out.stopped.unwrap_or_default();
                                eprintln!(
                                    "dem-bridge worker: job {} ({}) cancelled ({reason}): {how}",
                                    req.job_id, req.kind
                                );
                                let _ = std::fs::remove_dir_all(&p.scratch);
                                bg.pack(reply(
                                    req.job_id,
                                    JobStatus::Failed,
                                    &format!("cancelled on the worker: {reason}; {how}"),
                                ))
                            }
                            _ => finish(&cache, &req, p, out.out, &mut bg),
                        };
                        eprintln!(
                            "dem-bridge worker: job {} ({}) answered in {:.3} s: status {}{}",
                            req.job_id,
                            req.kind,
                            t0.elapsed().as_secs_f64(),
                            r.status,
                            if r.worker_died {
                                ", the simulator died"
                            } else {
                                ""
                            }
                        );
                        bg.running = 0;
                        bg.forwarding = false;
                        bg.last_reply = Some(r.clone());
                        bg.answer(id, r);
                    }
                }
                Err(mpsc::TryRecvError::Empty) => {}
                Err(mpsc::TryRecvError::Disconnected) => {
                    break Err(anyhow!("the job thread has ended"));
                }
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    stop.store(true, Ordering::Relaxed);
    if let Some(c) = &current {
        c.cancel.store(true, Ordering::Relaxed);
    }
    drop(job_tx);
    let _ = thread.join();
    eprintln!(
        "dem-bridge worker: counters {:?}, telemetry forwarded {}",
        bg.counters,
        bg.telemetry.as_ref().map_or(0, |t| t.forwarded)
    );
    result
}

/// The job the worker runs.
struct Current {
    id: RmwRequestId,
    req: WorkRequest,
    prepared: Prepared,
    t0: Instant,
    /// Set to stop the job (read by the job thread's [`Worker::run_until`]).
    cancel: Arc<AtomicBool>,
    /// Why it was cancelled, once it was.
    cancelled: Option<String>,
}

/// Fetches the missing inputs and maps the job's paths into the cache and a scratch directory.
fn prepare(
    cfg: &AgentConfig,
    cache: &Cache,
    req: &WorkRequest,
    checkpoints: &Client<ChunkRequest, ChunkReply>,
    bg: &mut Background,
) -> Result<Prepared> {
    let servo = parse_servo(&req.servo)?;
    let spec = match req.spec_file.first() {
        None => req.spec.clone(),
        Some(f) => {
            let bytes = fetch(checkpoints, f, Duration::from_secs(60), &mut || bg.tick())?;
            String::from_utf8(bytes).context("field `spec_file`: the spec is not UTF-8")?
        }
    };
    let mut job = Job::parse(&spec).map_err(|e| anyhow!("job spec: {e}"))?;
    if job.kind().code() != req.kind {
        anyhow::bail!(
            "field `kind`: {} but the spec is a {} job",
            req.kind,
            job.kind()
        );
    }
    let scratch = cfg.cache.join("jobs").join(req.job_id.to_string());
    std::fs::create_dir_all(&scratch).with_context(|| format!("creating {}", scratch.display()))?;
    let mut outputs = Vec::new();
    let mut renames = Vec::new();
    for (k, (role, path)) in job.paths_mut().into_iter().enumerate() {
        let original = path.clone();
        let local = match role {
            PathRole::Input => {
                let spec_path = original.display().to_string();
                let f = req
                    .inputs
                    .iter()
                    .find(|f| f.path == spec_path)
                    .ok_or_else(|| anyhow!("field `inputs`: no digest for input {spec_path}"))?;
                if cache.get(&f.digest).is_some() {
                    bg.counters.cache_hits += 1;
                } else {
                    let t0 = Instant::now();
                    let chunks = super::chunk_count(f.len as usize, super::chunk_size());
                    let bytes = fetch(
                        checkpoints,
                        f,
                        Duration::from_secs(60 + f.len / 100_000),
                        &mut || bg.tick(),
                    )?;
                    bg.counters.chunks_in += u64::from(chunks);
                    write_atomic(&cache.blob(&f.digest), &bytes)?;
                    eprintln!(
                        "dem-bridge worker: fetched {} ({} bytes, {chunks} chunks) in {:.3} s",
                        f.path,
                        f.len,
                        t0.elapsed().as_secs_f64()
                    );
                }
                cache.blob(&f.digest)
            }
            PathRole::Output => {
                let name = original
                    .file_name()
                    .map(|n| n.to_string_lossy().to_string())
                    .unwrap_or_else(|| "out".into());
                let local = scratch.join(format!("{k}_{name}"));
                outputs.push((original.clone(), local.clone()));
                local
            }
        };
        renames.push((local.display().to_string(), original.display().to_string()));
        *path = local;
    }
    Ok(Prepared {
        job,
        servo,
        outputs,
        scratch,
        renames,
    })
}

/// Replaces every string of `v` that is a local path by the spec's path.
fn rename_paths(v: &mut serde_json::Value, renames: &[(String, String)]) {
    match v {
        serde_json::Value::String(s) => {
            if let Some((_, orig)) = renames.iter().find(|(local, _)| local == s) {
                *s = orig.clone();
            }
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(|x| rename_paths(x, renames)),
        serde_json::Value::Object(m) => m.values_mut().for_each(|x| rename_paths(x, renames)),
        _ => {}
    }
}

/// The answer to a finished job: its outputs moved into the cache and served by digest.
fn finish(
    cache: &Cache,
    req: &WorkRequest,
    p: Prepared,
    out: Result<Answer, JobError>,
    bg: &mut Background,
) -> WorkReply {
    let mut r = match out {
        Ok(Answer { status, mut detail }) => {
            rename_paths(&mut detail, &p.renames);
            reply(req.job_id, status, &detail.to_string())
        }
        Err(JobError::WorkerDied { status, .. }) => {
            let mut r = reply(
                req.job_id,
                JobStatus::Failed,
                &format!("the remote simulator died during the job ({status})"),
            );
            r.worker_died = true;
            r
        }
        Err(JobError::Failed { status, detail, .. }) => {
            let code = if status == "Rejected" {
                JobStatus::Rejected
            } else {
                JobStatus::Failed
            };
            reply(req.job_id, code, &detail)
        }
        Err(e) => reply(req.job_id, JobStatus::Failed, &e.to_string()),
    };
    if r.status == JobStatus::Ok.code() || r.status == JobStatus::NotConverged.code() {
        // the records of earlier jobs are not asked again
        bg.served.clear();
        for (original, local) in &p.outputs {
            match move_to_cache(cache, local) {
                Ok(Some((digest, bytes))) => {
                    r.outputs.push(FileRef {
                        path: original.display().to_string(),
                        digest: digest.clone(),
                        len: bytes.len() as u64,
                    });
                    bg.served.insert(digest, Arc::new(bytes));
                }
                // not written (a fork not reached): nothing to give back
                Ok(None) => {}
                Err(e) => {
                    r = reply(req.job_id, JobStatus::Failed, &format!("{e:#}"));
                    break;
                }
            }
        }
    }
    let _ = std::fs::remove_dir_all(&p.scratch);
    bg.pack(r)
}

fn move_to_cache(cache: &Cache, local: &Path) -> Result<Option<(String, Vec<u8>)>> {
    let bytes = match std::fs::read(local) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("reading output {}", local.display())),
    };
    let digest = super::digest(&bytes);
    let blob = cache.blob(&digest);
    std::fs::rename(local, &blob)
        .with_context(|| format!("moving {} into the cache", local.display()))?;
    Ok(Some((digest, bytes)))
}
