//! The campaign scheduler: expands the programme into campaign jobs as their inputs appear
//! (prepare → biaxial with forks → one fine equilibration per investigation point reached →
//! the probe rose of every equilibrated point), dispatches them to a pool of workers, keeps the
//! journal, re-queues the job of a worker that dies, and writes the outputs.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use dem_bus::jobs::Job;
use dem_msgs::JobStatus;
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::Serialize;

use crate::campaign::{ProbeKey, Resolved};
use crate::journal::{Journal, Status};
use crate::outputs;
use crate::worker::{Answer, JobError, ServoArgs, Transport, Worker};

/// Settings of a campaign run that are not part of the campaign.
#[derive(Debug, Clone)]
pub struct Options {
    /// Directory of the node binaries (`dem-sim`, `dem-servo`, `dem-recorder`).
    pub bin_dir: PathBuf,
    /// Show progress bars (on a terminal).
    pub progress: bool,
    /// Re-queues of one job after worker deaths before it is marked failed.
    pub max_deaths: usize,
    /// Journal entries to forget before starting (id prefixes): those jobs run again.
    pub forget: Vec<String>,
    /// Engine threads of each worker for the jobs that run side by side (default: cores /
    /// workers); results do not depend on it.
    pub engine_threads: Option<usize>,
    /// Subscribers of the campaign's results (`crate::publish`) besides its recorder, e.g. a
    /// live analysis: the first publication waits for them.
    pub result_subscribers: usize,
    /// Longest wait for those subscribers (and the recorder); zero: do not wait.
    pub subscriber_wait: Duration,
}

/// What a campaign job is.
#[derive(Debug, Clone, PartialEq)]
pub enum Kind {
    /// Preparation of the specimen.
    Prepare,
    /// Biaxial loading with the forks.
    Biaxial,
    /// Fine equilibration of investigation point `i`.
    Hold(usize),
    /// One probe.
    Probe(ProbeKey),
}

/// A campaign job: sim jobs run in order on one worker.
#[derive(Debug, Clone)]
pub struct CampaignJob {
    /// Journal id.
    pub id: String,
    /// What it is.
    pub kind: Kind,
    /// The sim jobs.
    pub jobs: Vec<Job>,
    /// The servo they need.
    pub servo: ServoArgs,
    /// Whether the job runs alone (preparation, biaxial test: nothing else can run meanwhile,
    /// so its engine gets every core) or beside others (holds, probes: cores / workers).
    pub alone: bool,
}

/// File layout of a campaign's output directory.
#[derive(Debug, Clone, Serialize)]
pub struct Layout {
    /// The directory.
    pub root: PathBuf,
}

impl Layout {
    /// `root/rel`.
    pub fn path(&self, rel: &str) -> PathBuf {
        self.root.join(rel)
    }
    /// The journal.
    pub fn journal(&self) -> PathBuf {
        self.path("journal.json")
    }
    /// The prepared specimen.
    pub fn prepared(&self) -> PathBuf {
        self.path("checkpoints/prepared.ckpt.json")
    }
    /// The end of the biaxial test.
    pub fn biaxial_end(&self) -> PathBuf {
        self.path("checkpoints/biaxial_end.ckpt.json")
    }
    /// The raw fork of point `i`.
    pub fn fork(&self, i: usize) -> PathBuf {
        self.path(&format!("checkpoints/fork_p{i}.ckpt.json"))
    }
    /// The finely equilibrated point `i`.
    pub fn point(&self, i: usize) -> PathBuf {
        self.path(&format!("checkpoints/point_p{i}.ckpt.json"))
    }
    /// The hold outcome of point `i`.
    pub fn hold(&self, i: usize) -> PathBuf {
        self.path(&format!("points/point_p{i}.hold.json"))
    }
    /// The contact network of the equilibrated point `i`.
    pub fn network(&self, i: usize) -> PathBuf {
        self.path(&format!("points/point_p{i}.network.json"))
    }
    /// The loading curve (envelope).
    pub fn curve(&self) -> PathBuf {
        self.path("loading_curve.json")
    }
    /// A probe result.
    pub fn probe(&self, key: &ProbeKey) -> PathBuf {
        self.path(&format!("probes/{}.json", key.id()))
    }
    /// Logs of the nodes.
    pub fn logs(&self) -> PathBuf {
        self.path("logs")
    }
    /// MCAP log of worker `k`.
    pub fn mcap(&self, run: &str) -> PathBuf {
        self.path(&format!("mcap/{run}.mcap"))
    }
}

/// The servo arguments of the preparation (`compression = true`) and of every later stage.
pub fn servo_args(r: &Resolved, compression: bool) -> Result<ServoArgs> {
    let lab = r
        .preparation
        .initial_lab()
        .context("building the specimen's time step and servo gains")?;
    let law = r.preparation.contact_law()?;
    let sv = &r.preparation.servo;
    let t0 = r.preparation.scale.time_unit();
    let inertia = if compression {
        r.preparation.compression_inertia
    } else {
        r.biaxial.servo_max_inertia
    };
    Ok(ServoArgs {
        law: sv.law.clone(),
        modulus: sv.modulus_over_kn * law.kn,
        relax_time: sv.relax_periods * sv.control_period as f64 * lab.sim.dt,
        max_rate: inertia / t0,
    })
}

/// Digest of what a campaign computes: the resolved campaign without the settings that do not
/// change a single result (number of workers, recording, composition mode, warnings, the
/// spelling of the output path), so a campaign can be
/// resumed with another number of workers.
pub fn identity_digest(r: &Resolved) -> String {
    let mut id = r.clone();
    id.workers = 0;
    id.remote.clear();
    id.record = false;
    id.compose_servo = false;
    id.snapshot_every = 0;
    id.warnings.clear();
    id.output = PathBuf::new();
    dem_sim::checkpoint::digest(&id)
}

/// The forks the biaxial job reached, `(index, step, ratio)`.
pub fn forks_reached(journal: &Journal) -> Vec<(usize, u64, f64)> {
    let Some(d) = journal.detail("biaxial") else {
        return Vec::new();
    };
    d["forks"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|f| {
                    Some((
                        f["index"].as_u64()? as usize,
                        f["step"].as_u64()?,
                        f["ratio"].as_f64()?,
                    ))
                })
                .collect()
        })
        .unwrap_or_default()
}

/// The jobs whose inputs exist and that are neither finished nor running, in a fixed order.
pub fn ready_jobs(
    r: &Resolved,
    layout: &Layout,
    journal: &Journal,
    servo: &ServoArgs,
    prep_servo: &ServoArgs,
) -> Vec<CampaignJob> {
    let mut out = Vec::new();
    let todo = |id: &str| journal.status(id).is_none();
    let done = |id: &str| journal.status(id) == Some(Status::Done);
    if todo("prepare") {
        out.push(CampaignJob {
            id: "prepare".into(),
            kind: Kind::Prepare,
            jobs: vec![Job::Prepare {
                spec: Box::new(r.preparation.clone()),
                checkpoint: layout.prepared(),
            }],
            servo: prep_servo.clone(),
            alone: true,
        });
        return out;
    }
    if !done("prepare") {
        return out;
    }
    if todo("biaxial") {
        out.push(CampaignJob {
            id: "biaxial".into(),
            kind: Kind::Biaxial,
            jobs: vec![
                Job::LoadCheckpoint {
                    path: layout.prepared(),
                },
                Job::Biaxial {
                    spec: r.biaxial,
                    fork_ratios: r.stress_ratios.clone(),
                    forks: (0..r.stress_ratios.len()).map(|i| layout.fork(i)).collect(),
                    curve: layout.curve(),
                    checkpoint: layout.biaxial_end(),
                },
            ],
            servo: servo.clone(),
            alone: true,
        });
        return out;
    }
    if !done("biaxial") {
        return out;
    }
    let forks = forks_reached(journal);
    for &(i, _, _) in &forks {
        let id = format!("hold_p{i}");
        if todo(&id) {
            out.push(CampaignJob {
                id,
                kind: Kind::Hold(i),
                jobs: vec![
                    Job::LoadCheckpoint {
                        path: layout.fork(i),
                    },
                    Job::HoldPoint {
                        criteria: r.fine,
                        max_steps: r.hold_max_steps,
                        check_every: r.hold_check_every,
                        result: layout.hold(i),
                        checkpoint: layout.point(i),
                        network: layout.network(i),
                    },
                ],
                servo: servo.clone(),
                alone: false,
            });
        }
    }
    for &(i, _, _) in &forks {
        if !done(&format!("hold_p{i}")) {
            continue;
        }
        for key in longest_first(r.rose(i)) {
            let id = format!("probe_{}", key.id());
            if todo(&id) {
                out.push(CampaignJob {
                    id,
                    kind: Kind::Probe(key),
                    jobs: vec![
                        Job::LoadCheckpoint {
                            path: layout.point(i),
                        },
                        Job::Probe {
                            spec: r.probe_spec(&key),
                            result: layout.probe(&key),
                        },
                    ],
                    servo: servo.clone(),
                    alone: false,
                });
            }
        }
    }
    out
}

/// A rose's probes in the order they are handed out: the longest first, so that the pool does
/// not end on one long probe while the other workers idle (results do not depend on the order
/// or the worker). The duration grows with the amplitude (the ramp, and the plastic strain the
/// hold lets develop), so: the control probe (it holds a fixed number of steps, about a large
/// probe's duration), then the large set from its top level, then the small set from its top
/// level; the rose order within a level.
fn longest_first(mut keys: Vec<ProbeKey>) -> Vec<ProbeKey> {
    keys.sort_by_key(|k| std::cmp::Reverse((k.level == 0, k.large, k.level)));
    keys
}

/// How a campaign run ended.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// Whether every job finished (done, not converged or failed).
    pub complete: bool,
    /// Whether a signal stopped it.
    pub interrupted: bool,
    /// Jobs finished in this session.
    pub finished_this_session: usize,
    /// Wall time of this session, seconds.
    pub seconds: f64,
    /// Worker restarts after deaths.
    pub worker_restarts: usize,
}

enum ToWorker {
    Run(Box<CampaignJob>),
    Stop,
}

enum FromWorker {
    /// A job ended.
    Done {
        worker: usize,
        id: String,
        result: Result<Vec<Answer>, JobError>,
        /// Whether the worker takes the next job now (a remote worker that died is out of the
        /// pool until it answers again: [`FromWorker::Ready`]).
        available: bool,
    },
    /// A remote worker answers (at the start, or again after it was lost).
    Ready { worker: usize },
}

/// How often a lost remote worker's link is started again to look for it.
const REMOTE_RETRY: Duration = Duration::from_secs(2);

/// Waits until a remote worker answers (its link serves), retrying until `stop`, a
/// [`ToWorker::Stop`] or the end of the channel; `false` if it should end.
fn wait_remote(
    worker: &mut Worker,
    servo: &ServoArgs,
    rx: &mpsc::Receiver<ToWorker>,
    stop: &AtomicBool,
) -> bool {
    loop {
        if stop.load(Ordering::Relaxed) {
            return false;
        }
        match worker.connect(servo, Duration::from_secs(3600)) {
            Ok(true) => return true,
            Ok(false) => {}
            Err(e) => eprintln!(
                "dem-orchestrator: remote worker {} not reachable: {e:#}",
                worker.index
            ),
        }
        let t0 = Instant::now();
        while t0.elapsed() < REMOTE_RETRY {
            match rx.try_recv() {
                Ok(ToWorker::Stop) | Err(mpsc::TryRecvError::Disconnected) => return false,
                // nothing is dispatched to a worker that is not ready
                Ok(ToWorker::Run(_)) | Err(mpsc::TryRecvError::Empty) => {}
            }
            if stop.load(Ordering::Relaxed) {
                return false;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

fn worker_thread(
    mut worker: Worker,
    rx: mpsc::Receiver<ToWorker>,
    tx: mpsc::Sender<FromWorker>,
    pid_file: PathBuf,
    stop: Arc<AtomicBool>,
    threads: [usize; 2],
    remote_servo: ServoArgs,
) {
    let write_pid = |w: &Worker| {
        if let Some(pid) = w.sim_pid() {
            let _ = std::fs::write(&pid_file, pid.to_string());
        }
    };
    write_pid(&worker);
    if worker.is_remote() {
        if !wait_remote(&mut worker, &remote_servo, &rx, &stop) {
            worker.abandon();
            return;
        }
        write_pid(&worker);
        if tx
            .send(FromWorker::Ready {
                worker: worker.index,
            })
            .is_err()
        {
            return;
        }
    }
    while let Ok(msg) = rx.recv() {
        let job = match msg {
            ToWorker::Run(job) => job,
            ToWorker::Stop => break,
        };
        let mut answers = Vec::new();
        let mut result = Ok(());
        let want = if job.alone { threads[0] } else { threads[1] };
        if let Err(e) = worker.ensure_sim(want, &job.servo) {
            result = Err(JobError::Other {
                worker: worker.index,
                source: e,
            });
        }
        write_pid(&worker);
        for sim_job in job.jobs.iter().filter(|_| result.is_ok()) {
            match worker.run_until(sim_job, &job.servo, &stop) {
                Ok(a) => answers.push(a),
                Err(e) => {
                    result = Err(e);
                    break;
                }
            }
        }
        if let Err(JobError::Interrupted { .. }) = &result {
            worker.abandon();
            return;
        }
        let died = matches!(&result, Err(JobError::WorkerDied { .. }));
        if died {
            if let Err(e) = worker.restart() {
                eprintln!(
                    "dem-orchestrator: restarting worker {}: {e:#}",
                    worker.index
                );
            }
            write_pid(&worker);
        }
        let remote_died = died && worker.is_remote();
        let msg = FromWorker::Done {
            worker: worker.index,
            id: job.id.clone(),
            result: result.map(|_| answers),
            available: !remote_died,
        };
        if tx.send(msg).is_err() {
            break;
        }
        if remote_died {
            // out of the pool until it answers again; its job is already re-queued
            if !wait_remote(&mut worker, &job.servo, &rx, &stop) {
                worker.abandon();
                return;
            }
            write_pid(&worker);
            if tx
                .send(FromWorker::Ready {
                    worker: worker.index,
                })
                .is_err()
            {
                break;
            }
        }
    }
    worker.shutdown();
}

/// Runs (or resumes) a campaign until every job is finished or `stop` is set.
pub fn run_campaign(r: &Resolved, opts: &Options, stop: Arc<AtomicBool>) -> Result<RunSummary> {
    let started = Instant::now();
    let layout = Layout {
        root: r.output.clone(),
    };
    for dir in ["checkpoints", "points", "probes", "logs", "mcap"] {
        std::fs::create_dir_all(layout.path(dir))
            .with_context(|| format!("creating {}", layout.path(dir).display()))?;
    }
    let digest = identity_digest(r);
    let mut journal = Journal::open(&layout.journal(), &digest)?;
    for prefix in &opts.forget {
        let n = journal.forget(prefix);
        eprintln!("dem-orchestrator: forgot {n} job(s) starting with `{prefix}`: they run again");
    }
    journal.save(&layout.journal())?;
    // each worker's engine gets an equal share of the cores (rayon threads)
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let engine_threads = opts
        .engine_threads
        .unwrap_or(cores / r.workers.max(1))
        .max(1);
    for w in &r.warnings {
        eprintln!("dem-orchestrator: warning: {w}");
    }
    let servo = servo_args(r, false)?;
    let prep_servo = servo_args(r, true)?;
    // the results on /dem/<name>/ (and the campaign's recorder), caught up with the disk
    let mut results = crate::publish::Results::start(
        r,
        &layout,
        &opts.bin_dir,
        opts.result_subscribers,
        opts.subscriber_wait,
    )?;
    publish_results(&mut results, r, &layout, &journal);

    // the workers
    let (res_tx, res_rx) = mpsc::channel::<FromWorker>();
    let mut senders = Vec::new();
    let mut threads = Vec::new();
    let remote_servo = servo.clone();
    let total = r.workers + r.remote.len();
    for k in 0..total {
        let transport = match k.checked_sub(r.workers).and_then(|i| r.remote.get(i)) {
            Some(remote) => Transport::Dds(remote.clone()),
            None => Transport::SharedMemory,
        };
        // a remote worker's link publishes its simulator's topics on this worker's run
        let record = r.record.then(|| layout.mcap(&format!("{}_w{k}", r.name)));
        let remote_servo = remote_servo.clone();
        let (tx, rx) = mpsc::channel();
        let res = res_tx.clone();
        let pid_file = layout.logs().join(format!("{}_w{k}.sim.pid", r.name));
        let (name, bin_dir, logs) = (r.name.clone(), opts.bin_dir.clone(), layout.logs());
        let (compose, snapshots) = (r.compose_servo, r.snapshot_every);
        let (up_tx, up_rx) = mpsc::channel::<Result<()>>();
        let stop_worker = stop.clone();
        senders.push(tx);
        // iceoryx2 ports stay in the thread that made them
        threads.push(std::thread::spawn(move || {
            match Worker::start_with(&name, k, &bin_dir, &logs, record, engine_threads, transport) {
                Ok(worker) => {
                    let worker = worker
                        .with_composed_servo(compose)
                        .with_snapshots(snapshots);
                    let _ = up_tx.send(Ok(()));
                    worker_thread(
                        worker,
                        rx,
                        res,
                        pid_file,
                        stop_worker,
                        [cores, engine_threads],
                        remote_servo,
                    );
                }
                Err(e) => {
                    let _ = up_tx.send(Err(e));
                }
            }
        }));
        up_rx
            .recv()
            .context("a worker thread ended while starting")?
            .with_context(|| format!("starting worker {k}"))?;
    }
    drop(res_tx);

    let progress = Progress::new(r, opts.progress, &journal)?;
    // remote workers join the pool when they answer
    let mut idle: Vec<usize> = (0..r.workers).rev().collect();
    let mut unavailable = r.remote.len();
    let mut in_flight: Vec<String> = Vec::new();
    let mut finished = 0usize;
    let mut restarts = 0usize;
    let mut interrupted = false;
    loop {
        if stop.load(Ordering::Relaxed) {
            interrupted = true;
            break;
        }
        let ready: Vec<CampaignJob> = ready_jobs(r, &layout, &journal, &servo, &prep_servo)
            .into_iter()
            .filter(|j| !in_flight.contains(&j.id))
            .collect();
        let mut ready = ready.into_iter().peekable();
        while let Some(&w) = idle.last() {
            let Some(job) = ready.next() else { break };
            idle.pop();
            journal.start(&job.id, w);
            in_flight.push(job.id.clone());
            progress.started(&job);
            senders[w]
                .send(ToWorker::Run(Box::new(job)))
                .context("dispatching a job")?;
        }
        journal.save(&layout.journal())?;
        // done when nothing runs and nothing is left, or nothing is left that a worker could
        // still take (remote workers not yet answering may join)
        if in_flight.is_empty() && (ready.peek().is_none() || unavailable == 0) {
            break;
        }
        let msg = match res_rx.recv_timeout(Duration::from_millis(200)) {
            Ok(m) => m,
            Err(mpsc::RecvTimeoutError::Timeout) => continue,
            Err(mpsc::RecvTimeoutError::Disconnected) => bail!("every worker thread ended"),
        };
        let (msg_worker, msg_id, msg_result, available) = match msg {
            FromWorker::Ready { worker } => {
                progress.note(&format!("worker {worker} (remote) answers: in the pool"));
                unavailable = unavailable.saturating_sub(1);
                idle.push(worker);
                continue;
            }
            FromWorker::Done {
                worker,
                id,
                result,
                available,
            } => (worker, id, result, available),
        };
        if available {
            idle.push(msg_worker);
        } else {
            unavailable += 1;
            progress.note(&format!(
                "worker {msg_worker} (remote) lost: out of the pool until it answers again"
            ));
        }
        in_flight.retain(|id| *id != msg_id);
        match msg_result {
            Ok(answers) => {
                let last = answers.last();
                let status = match last.map(|a| a.status) {
                    Some(JobStatus::NotConverged) => Status::NotConverged,
                    _ => Status::Done,
                };
                let outcome = if status == Status::Done {
                    "done"
                } else {
                    "not_converged"
                };
                journal.finish(&msg_id, status, outcome, last.map(|a| a.detail.clone()));
                finished += 1;
                if msg_id == "biaxial" {
                    outputs::write_loading_curve(&layout).context("writing the loading curve")?;
                }
                progress.finished(&msg_id, status, &journal);
            }
            Err(JobError::WorkerDied { worker, status }) => {
                restarts += 1;
                let deaths = journal.deaths(&msg_id) + 1;
                let text = format!("worker died: worker {worker} ({status})");
                progress.note(&format!("{}: {text}; re-queued", msg_id));
                if deaths > opts.max_deaths {
                    journal.finish(&msg_id, Status::Failed, &text, None);
                } else {
                    // stays `running` with a finished attempt: dispatched again
                    journal.finish(&msg_id, Status::Running, &text, None);
                }
            }
            Err(JobError::Interrupted { .. }) => {
                // stays `running`: dispatched again on resume
            }
            Err(e) if stop.load(Ordering::Relaxed) => {
                // a job that a signal broke (Ctrl-C reaches the workers too) runs again on
                // resume: it is not a failure of the job
                progress.note(&format!("{}: stopped by the signal ({e})", msg_id));
                journal.finish(&msg_id, Status::Running, "interrupted by a signal", None);
            }
            Err(e) => {
                let text = format!("failed: {e}");
                progress.note(&format!("{}: {text}", msg_id));
                journal.finish(
                    &msg_id,
                    Status::Failed,
                    &text,
                    Some(serde_json::json!({ "error": e.to_string() })),
                );
                finished += 1;
            }
        }
        journal.save(&layout.journal())?;
        publish_results(&mut results, r, &layout, &journal);
    }
    for tx in &senders {
        let _ = tx.send(ToWorker::Stop);
    }
    if interrupted {
        // jobs in flight stay `running` in the journal and are re-run on resume; the workers
        // are stopped now (their partial jobs are lost, nothing finished is)
        eprintln!(
            "dem-orchestrator: interrupted; {} job(s) in flight will run again on resume",
            in_flight.len()
        );
    }
    drop(senders);
    for t in threads {
        let _ = t.join();
    }
    journal.save(&layout.journal())?;
    progress.finish();
    // complete: nothing left to run, and the specimen and its loading exist (a failed
    // preparation or biaxial test leaves nothing to run, but the campaign is not complete)
    let complete = !interrupted
        && ready_jobs(r, &layout, &journal, &servo, &prep_servo).is_empty()
        && journal.status("prepare") == Some(Status::Done)
        && journal.status("biaxial") == Some(Status::Done);
    let summary = RunSummary {
        complete,
        interrupted,
        finished_this_session: finished,
        seconds: started.elapsed().as_secs_f64(),
        worker_restarts: restarts,
    };
    outputs::write_all(r, &layout, &journal, &summary).context("writing the outputs")?;
    if let Err(e) = results.end(r, &layout, &journal, summary.complete) {
        eprintln!("dem-orchestrator: publishing the end of the results: {e:#}");
    }
    Ok(summary)
}

/// Publishes what is new (best effort: the results are on disk whatever happens).
fn publish_results(
    results: &mut crate::publish::Results,
    r: &Resolved,
    layout: &Layout,
    journal: &Journal,
) {
    if let Err(e) = results.sync(r, layout, journal, false) {
        eprintln!("dem-orchestrator: publishing results: {e:#}");
    }
}

/// Progress bars (stages; probes with ETA) and the campaign's progress topic.
struct Progress {
    _multi: MultiProgress,
    stages: ProgressBar,
    probes: ProgressBar,
    publisher: Option<
        iceoryx2::port::publisher::Publisher<dem_bus::ports::Svc, dem_msgs::JobProgress, ()>,
    >,
    _node: Option<iceoryx2::prelude::Node<dem_bus::ports::Svc>>,
    probes_per_point: u64,
}

impl Progress {
    fn new(r: &Resolved, show: bool, journal: &Journal) -> Result<Progress> {
        let multi = MultiProgress::with_draw_target(if show {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        });
        let stages = multi.add(ProgressBar::new(2 + r.stress_ratios.len() as u64));
        stages.set_style(
            ProgressStyle::with_template("stages {bar:30} {pos}/{len} {msg}")
                .context("progress style")?,
        );
        let per_point = r.rose(0).len() as u64;
        let probes = multi.add(ProgressBar::new(per_point * r.stress_ratios.len() as u64));
        probes.set_style(
            ProgressStyle::with_template(
                "probes {bar:30} {pos}/{len} [{elapsed_precise}, ETA {eta_precise}] {msg}",
            )
            .context("progress style")?,
        );
        let count = |prefix: &str| {
            journal
                .entries
                .iter()
                .filter(|(id, e)| id.starts_with(prefix) && e.status.finished())
                .count() as u64
        };
        stages.set_position(count("prepare") + count("biaxial") + count("hold_"));
        probes.set_position(count("probe_"));
        // monitoring is best effort: without shared memory the campaign still runs
        let (node, publisher) = match dem_bus::ports::node(&format!("orchestrator_{}", r.name))
            .and_then(|node| {
                let p = dem_bus::ports::pubsub::<dem_msgs::JobProgress>(
                    &node,
                    &r.name,
                    dem_msgs::topics::JOB_PROGRESS,
                )?
                .publisher_builder()
                .create()
                .context("creating the campaign progress publisher")?;
                Ok((node, p))
            }) {
            Ok((n, p)) => (Some(n), Some(p)),
            Err(e) => {
                eprintln!("dem-orchestrator: no progress topic: {e:#}");
                (None, None)
            }
        };
        Ok(Progress {
            _multi: multi,
            stages,
            probes,
            publisher,
            _node: node,
            probes_per_point: per_point,
        })
    }

    fn started(&self, job: &CampaignJob) {
        if !matches!(job.kind, Kind::Probe(_)) {
            self.stages.set_message(format!("running {}", job.id));
        }
    }

    fn note(&self, text: &str) {
        self.stages.println(format!("dem-orchestrator: {text}"));
    }

    fn finished(&self, id: &str, status: Status, journal: &Journal) {
        if id.starts_with("probe_") {
            self.probes.inc(1);
        } else {
            self.stages.inc(1);
            self.note(&format!("{id}: {status:?}"));
            if id == "biaxial" {
                let reached = forks_reached(journal).len() as u64;
                // ratios not reached have no hold nor probes
                self.stages.set_length(2 + reached);
                self.probes.set_length(self.probes_per_point * reached);
            }
        }
        if let Some(p) = &self.publisher {
            let done = self.probes.position();
            let total = self.probes.length().unwrap_or(0).max(1);
            let mut m = dem_msgs::JobProgress {
                job_id: 0,
                header: dem_msgs::Header::now(0, 0.0),
                fraction: done as f64 / total as f64,
                steps_done: done,
                ..Default::default()
            };
            let _ = m.set_message(&format!("{id} {status:?}; probes {done}/{total}"));
            if m.validate().is_ok() {
                let _ = p.send_copy(m);
            }
        }
    }

    fn finish(&self) {
        self.stages.finish();
        self.probes.finish();
    }
}

/// The directory of the running executable (where the node binaries are built).
pub fn default_bin_dir() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the running executable")?;
    Ok(exe
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from(".")))
}
