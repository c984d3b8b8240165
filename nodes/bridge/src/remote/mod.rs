//! Scale-out over DDS: the orchestrator's job protocol carried to a sim worker on another host.
//!
//! ```text
//! orchestrator ──iceoryx2 /dem/<run>/jobs──> dem-bridge link ══DDS══> dem-bridge worker
//!                                                                       │ iceoryx2 (local)
//!                                                                       └─> dem-sim --serve + dem-servo
//! ```
//!
//! * [`link`] (`dem-bridge link`, started by the orchestrator for each `[[run.remote]]`
//!   worker) serves the worker's iceoryx2 job service `/dem/<run>/jobs` exactly like a local
//!   simulator, and forwards every job over DDS.
//! * [`agent`] (`dem-bridge worker --name NAME`, on the remote host) serves the ROS 2 service
//!   `/dem/<name>/jobs` and runs each job on its own local `dem-sim --serve` + `dem-servo` (in
//!   lock step over local shared memory) through the orchestrator's [`Worker`].
//!
//! On DDS (ros2-client, [`ServiceMapping::Enhanced`]) a remote worker `<name>` has:
//!
//! | DDS name | what |
//! |---|---|
//! | `rq/dem/<name>/jobsRequest`, `rr/dem/<name>/jobsReply` | [`WorkRequest`] → [`WorkReply`]: the same JSON job spec and the same result, plus the files by digest |
//! | `rq/dem/<name>/checkpointsRequest`, `rr/...Reply` | [`ChunkRequest`] → [`ChunkReply`], served by the link: the orchestrator's input files (checkpoints) by digest |
//! | `rq/dem/<name>/resultsRequest`, `rr/...Reply` | the same, served by the worker: the files a job wrote (probe records, checkpoints, networks) |
//! | `rt/dem/<name>/job_progress` | `dem_msgs/JobProgress` every 200 ms: the heartbeat, with the running job's id and the remote simulator's progress |
//!
//! Files are content-addressed (sha256 of the bytes) and move in chunks of [`CHUNK`] bytes,
//! each with its own sha256 and the total length; the receiver checks every chunk, the length
//! and the digest of the whole before it uses a file. The worker caches files by digest, so a
//! checkpoint crosses the network once per worker.
//!
//! [`Worker`]: dem_orchestrator::worker::Worker
//! [`ServiceMapping::Enhanced`]: ros2_client::ServiceMapping::Enhanced

pub mod agent;
pub mod link;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, anyhow, bail};
use ros2_client::{
    Client, Context, ContextOptions, Message, MessageTypeName, Name, Node, NodeName, NodeOptions,
    QosProfile, Server, ServiceMapping, ServiceTypeName,
    qos::{Durability, History, Reliability, WhenFull},
};
use serde::{Deserialize, Serialize};

/// Bytes per chunk of a file transfer. Every sample of a service must fit one UDP datagram:
/// ros2-client 0.12.1 / RustDDS 0.15.1 loses service replies that are fragmented (DATA_FRAG),
/// measured here on loopback with MTU 1500 (every reply above ~1.3 kB lost) and with MTU
/// 65536 (70 kB lost, 60 kB fine); topics fragment fine. 960 bytes of data fit a 1500-byte
/// MTU with the reply's digests and headers. On loopback or jumbo frames set
/// `DEM_DDS_CHUNK_BYTES` (e.g. 60000) on the fetching side.
pub const CHUNK: usize = 960;
/// Chunks asked ahead of the one awaited.
pub const WINDOW: u32 = 16;
/// Longest job spec or result detail sent inline in a job request or reply; a longer one
/// travels as a file (same chunks, same checks).
pub const INLINE_MAX: usize = 600;
/// Largest chunk a file service gives.
pub const MAX_CHUNK: usize = 4 << 20;

/// The chunk size of this process's transfers: `DEM_DDS_CHUNK_BYTES` if set (for
/// measurements), else [`CHUNK`].
pub fn chunk_size() -> usize {
    std::env::var("DEM_DDS_CHUNK_BYTES")
        .ok()
        .and_then(|v| v.trim().parse::<usize>().ok())
        .filter(|n| (1..=MAX_CHUNK).contains(n))
        .unwrap_or(CHUNK)
}
/// The job service of a remote worker: `/dem/<name>/jobs`.
pub const JOBS: &str = "jobs";
/// The link's file service (the orchestrator's inputs): `/dem/<name>/checkpoints`.
pub const CHECKPOINTS: &str = "checkpoints";
/// The worker's file service (the jobs' outputs): `/dem/<name>/results`.
pub const RESULTS: &str = "results";
/// The heartbeat and progress topic: `/dem/<name>/job_progress`.
pub const PROGRESS: &str = "job_progress";
/// [`WorkRequest::kind`] of a ping (answered at once, even while a job runs).
pub const KIND_PING: u32 = 0;
/// [`WorkRequest::kind`] of a cancel, whose `spec` is JSON `{"cancel": ID, "reason": TEXT}`:
/// the worker stops job `ID` (its simulator is stopped and started again), or with `ID` 0
/// whatever job it runs or has queued (a link sends that when it starts: any job then on the
/// worker belongs to a link that is gone). Answered at once under the cancel's own `job_id`;
/// the detail is JSON `{"cancelled": [ids]}`. Each cancelled job is also answered, with status
/// `Failed` and a detail that starts `cancelled on the worker`.
pub const KIND_CANCEL: u32 = 1000;
/// The remote simulator's topics forwarded by the worker for a job with
/// [`WorkRequest::telemetry`]: `/dem/<name>/sim/<topic>` for `cell_state` (`CellState`),
/// `events` (`Event`) and `job_progress` (`JobProgress`). The link publishes them on the
/// iceoryx2 topics of its run, where the orchestrator's recorder records them.
pub const TELEMETRY: [(&str, &str); 3] = [
    (dem_msgs::topics::CELL_STATE, "CellState"),
    (dem_msgs::topics::EVENTS, "Event"),
    (dem_msgs::topics::JOB_PROGRESS, "JobProgress"),
];

/// The link's heartbeat topic: `/dem/<name>/link_heartbeat`, a `dem_msgs/JobProgress` every
/// [`HEARTBEAT`] whose `job_id` is the job the link has in hand (0: none). A worker that hears
/// no link for its link deadline while it runs a job cancels the job.
pub const LINK_HEARTBEAT: &str = "link_heartbeat";
/// Period of the worker's heartbeat.
pub const HEARTBEAT: Duration = Duration::from_millis(200);

/// A file named by its content.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileRef {
    /// The path in the job spec (on the orchestrator's host).
    pub path: String,
    /// sha256 of the bytes, lower-case hex.
    pub digest: String,
    /// Length in bytes.
    pub len: u64,
}

/// A job for a remote worker (`rq/dem/<name>/jobsRequest`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorkRequest {
    /// Unique per attempt (the link's clock in ns): a late reply to an older attempt is
    /// recognised and discarded.
    pub job_id: u64,
    /// `dem_msgs/JobRequest` kind code, or [`KIND_PING`].
    pub kind: u32,
    /// The job spec, the same JSON document as on shared memory (`dem_bus::jobs::Job`), if at
    /// most [`INLINE_MAX`] bytes; else empty and named by `spec_file`.
    pub spec: String,
    /// The spec as a file on `checkpoints` (0 or 1 entries), when too long to go inline.
    pub spec_file: Vec<FileRef>,
    /// The servo the job needs: JSON `{"law","modulus","relax_time","max_rate"}`.
    pub servo: String,
    /// The files the job reads (paths of the spec), by digest.
    pub inputs: Vec<FileRef>,
    /// Forward the remote simulator's `cell_state`, `events` and `job_progress` on the
    /// [`TELEMETRY`] topics while this job runs (the orchestrator records them).
    pub telemetry: bool,
}

impl Message for WorkRequest {}

/// The answer of a remote worker (`rr/dem/<name>/jobsReply`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorkReply {
    /// The request's `job_id`.
    pub job_id: u64,
    /// `dem_msgs/JobResult` status code.
    pub status: u32,
    /// The result detail, as the simulator wrote it (paths are the spec's), if at most
    /// [`INLINE_MAX`] bytes; else empty and named by `detail_file`.
    pub detail: String,
    /// The detail as a file on `results` (0 or 1 entries), when too long to go inline.
    pub detail_file: Vec<FileRef>,
    /// The files the job wrote (paths of the spec), to fetch from the worker's `results`.
    pub outputs: Vec<FileRef>,
    /// The remote simulator died during the job (the orchestrator re-queues it).
    pub worker_died: bool,
}

impl Message for WorkReply {}

/// A chunk of a file, asked by digest.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChunkRequest {
    /// sha256 of the file.
    pub digest: String,
    /// Chunk index, from 0.
    pub index: u32,
    /// Bytes per chunk (the asker's choice, 1..=[`MAX_CHUNK`]; [`CHUNK`] by default).
    pub chunk_size: u32,
}

impl Message for ChunkRequest {}

/// One chunk of a file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChunkReply {
    /// sha256 of the whole file.
    pub digest: String,
    /// Chunk index.
    pub index: u32,
    /// Number of chunks of the file.
    pub chunks: u32,
    /// Length of the whole file in bytes.
    pub total_len: u64,
    /// sha256 of this chunk's bytes.
    pub sha256: String,
    /// The bytes.
    pub data: Vec<u8>,
    /// Why there is no chunk (unknown digest, index out of range); empty if there is one.
    pub error: String,
}

impl Message for ChunkReply {}

/// sha256 of `bytes`, lower-case hex.
pub fn digest(bytes: &[u8]) -> String {
    dem_sim::checkpoint::sha256_hex(bytes)
}

/// Number of chunks of `size` bytes of a file of `len` bytes (an empty file has one, empty,
/// chunk).
pub fn chunk_count(len: usize, size: usize) -> u32 {
    len.div_ceil(size.max(1)).max(1) as u32
}

/// The answer to `req` from the files of `files` (digest -> bytes).
pub fn chunk_reply(req: &ChunkRequest, files: &HashMap<String, Arc<Vec<u8>>>) -> ChunkReply {
    let mut reply = ChunkReply {
        digest: req.digest.clone(),
        index: req.index,
        chunks: 0,
        total_len: 0,
        sha256: String::new(),
        data: Vec::new(),
        error: String::new(),
    };
    let Some(bytes) = files.get(&req.digest) else {
        reply.error = format!("no file with digest {}", req.digest);
        return reply;
    };
    let size = req.chunk_size as usize;
    if !(1..=MAX_CHUNK).contains(&size) {
        reply.error = format!("chunk_size {size}: allowed 1..={MAX_CHUNK}");
        return reply;
    }
    let chunks = chunk_count(bytes.len(), size);
    reply.chunks = chunks;
    reply.total_len = bytes.len() as u64;
    if req.index >= chunks {
        reply.error = format!("chunk {} of {chunks}", req.index);
        return reply;
    }
    let start = req.index as usize * size;
    let end = (start + size).min(bytes.len());
    reply.data = bytes[start..end].to_vec();
    reply.sha256 = digest(&reply.data);
    reply
}

/// Checks one chunk against the file it belongs to: digest, index, count, length, checksum.
pub fn check_chunk(f: &FileRef, index: u32, size: usize, r: &ChunkReply) -> Result<()> {
    if !r.error.is_empty() {
        bail!("file {} ({}): {}", f.path, f.digest, r.error);
    }
    let chunks = chunk_count(f.len as usize, size);
    if r.total_len != f.len || r.chunks != chunks {
        bail!(
            "file {} ({}): total length {} in {} chunks, expected {} in {chunks}",
            f.path,
            f.digest,
            r.total_len,
            r.chunks,
            f.len
        );
    }
    let want = if index + 1 == chunks {
        f.len as usize - index as usize * size
    } else {
        size
    };
    if r.data.len() != want {
        bail!(
            "file {}: chunk {index} has {} bytes, expected {want}",
            f.path,
            r.data.len()
        );
    }
    if digest(&r.data) != r.sha256 {
        bail!("file {}: chunk {index} fails its checksum", f.path);
    }
    Ok(())
}

/// Fetches the file `f` chunk by chunk through `client`, [`WINDOW`] chunks ahead, resending a
/// chunk not answered within 2 s, and verifies every chunk, the length and the digest of the
/// whole. `background` runs between polls (heartbeats, serving); its error ends the
/// transfer. Gives up after `timeout`.
pub fn fetch(
    client: &Client<ChunkRequest, ChunkReply>,
    f: &FileRef,
    timeout: Duration,
    background: &mut dyn FnMut() -> Result<()>,
) -> Result<Vec<u8>> {
    let size = chunk_size();
    let chunks = chunk_count(f.len as usize, size);
    let mut parts: Vec<Option<Vec<u8>>> = vec![None; chunks as usize];
    let mut asked: Vec<Option<Instant>> = vec![None; chunks as usize];
    let mut done = 0u32;
    let mut first_missing = 0u32;
    let t0 = Instant::now();
    while done < chunks {
        if t0.elapsed() > timeout {
            bail!(
                "file {} ({}): {done} of {chunks} chunks received within {:.0} s",
                f.path,
                f.digest,
                timeout.as_secs_f64()
            );
        }
        while (first_missing as usize) < parts.len() && parts[first_missing as usize].is_some() {
            first_missing += 1;
        }
        let end = (first_missing + WINDOW).min(chunks);
        for index in first_missing..end {
            let k = index as usize;
            if parts[k].is_none() && asked[k].is_none_or(|t| t.elapsed() > Duration::from_secs(2)) {
                client
                    .send_request(ChunkRequest {
                        digest: f.digest.clone(),
                        index,
                        chunk_size: size as u32,
                    })
                    .map_err(|e| anyhow!("asking chunk {index} of {}: {e:?}", f.path))?;
                asked[k] = Some(Instant::now());
            }
        }
        let mut got = false;
        loop {
            match client.receive_response() {
                Ok(Some((_, r))) if r.digest == f.digest && r.index < chunks => {
                    got = true;
                    let k = r.index as usize;
                    if parts[k].is_none() {
                        check_chunk(f, r.index, size, &r)?;
                        parts[k] = Some(r.data);
                        done += 1;
                    }
                }
                // an answer to an earlier transfer
                Ok(Some(_)) => got = true,
                Ok(None) => break,
                Err(e) => bail!("receiving a chunk of {}: {e:?}", f.path),
            }
        }
        if !got {
            background()?;
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    let mut bytes = Vec::with_capacity(f.len as usize);
    for p in parts.into_iter().flatten() {
        bytes.extend_from_slice(&p);
    }
    if digest(&bytes) != f.digest {
        bail!(
            "file {}: the assembled {} bytes do not have digest {}",
            f.path,
            bytes.len(),
            f.digest
        );
    }
    Ok(bytes)
}

/// Writes `bytes` to `path` atomically (a temporary file renamed), making its directory.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(format!(".part{}", std::process::id()));
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))
}

/// Reliable, volatile, keep-last QoS of the services and the heartbeat.
pub fn qos(depth: usize) -> QosProfile {
    let mut q = QosProfile::publisher_default();
    q.reliability = Reliability::Reliable {
        when_full: WhenFull::DEFAULT,
    };
    q.history = History::KeepLast { depth };
    q.durability = Durability::Volatile;
    q
}

/// The DDS participant and ROS 2 node of a link or a worker.
pub struct Dds {
    /// The ROS 2 node.
    pub node: Node,
    /// The participant (dropped last).
    pub context: Context,
}

impl Dds {
    /// Joins DDS domain `domain` as node `name` in namespace `ns`.
    pub fn new(domain: u16, ns: &str, name: &str) -> Result<Dds> {
        let context = Context::with_options(ContextOptions::new().domain_id(domain))
            .map_err(|e| anyhow!("creating the DDS participant (domain {domain}): {e:?}"))?;
        let node_name =
            NodeName::new(ns, name).map_err(|e| anyhow!("ROS 2 node name {ns}/{name}: {e:?}"))?;
        let node = context
            .new_node(
                node_name,
                NodeOptions::new()
                    .enable_rosout(false)
                    .start_parameter_services(false),
            )
            .map_err(|e| anyhow!("creating the ROS 2 node {ns}/{name}: {e:?}"))?;
        Ok(Dds { node, context })
    }

    fn name(worker: &str, service: &str) -> Result<Name> {
        let full = format!("{}/{worker}/{service}", dem_msgs::NAMESPACE);
        Name::parse(&full).map_err(|e| anyhow!("ROS 2 name {full}: {e:?}"))
    }

    fn job_type() -> ServiceTypeName {
        ServiceTypeName::new(dem_msgs::PACKAGE, "RemoteJob")
    }

    fn chunk_type() -> ServiceTypeName {
        ServiceTypeName::new(dem_msgs::PACKAGE, "FileChunk")
    }

    /// Client of the job service of worker `worker`.
    pub fn job_client(&mut self, worker: &str) -> Result<Client<WorkRequest, WorkReply>> {
        let name = Self::name(worker, JOBS)?;
        self.node
            .create_client(
                ServiceMapping::Enhanced,
                &name,
                &Self::job_type(),
                qos(64),
                qos(64),
            )
            .map_err(|e| anyhow!("creating the DDS client of /dem/{worker}/jobs: {e:?}"))
    }

    /// Server of the job service of worker `worker`.
    pub fn job_server(&mut self, worker: &str) -> Result<Server<WorkRequest, WorkReply>> {
        let name = Self::name(worker, JOBS)?;
        self.node
            .create_server(
                ServiceMapping::Enhanced,
                &name,
                &Self::job_type(),
                qos(64),
                qos(64),
            )
            .map_err(|e| anyhow!("creating the DDS server of /dem/{worker}/jobs: {e:?}"))
    }

    /// Client of a file service (`checkpoints` or `results`) of worker `worker`.
    pub fn chunk_client(
        &mut self,
        worker: &str,
        service: &str,
    ) -> Result<Client<ChunkRequest, ChunkReply>> {
        let name = Self::name(worker, service)?;
        self.node
            .create_client(
                ServiceMapping::Enhanced,
                &name,
                &Self::chunk_type(),
                qos(64),
                qos(64),
            )
            .map_err(|e| anyhow!("creating the DDS client of /dem/{worker}/{service}: {e:?}"))
    }

    /// Server of a file service of worker `worker`.
    pub fn chunk_server(
        &mut self,
        worker: &str,
        service: &str,
    ) -> Result<Server<ChunkRequest, ChunkReply>> {
        let name = Self::name(worker, service)?;
        self.node
            .create_server(
                ServiceMapping::Enhanced,
                &name,
                &Self::chunk_type(),
                qos(64),
                qos(64),
            )
            .map_err(|e| anyhow!("creating the DDS server of /dem/{worker}/{service}: {e:?}"))
    }

    /// The telemetry topic `sim/<topic>` of worker `worker`, of type `ty` ([`TELEMETRY`]).
    pub fn telemetry_topic(
        &mut self,
        worker: &str,
        topic: &str,
        ty: &str,
    ) -> Result<ros2_client::dds::rustdds::Topic> {
        let name = Self::name(worker, &format!("sim/{topic}"))?;
        // reliable, keep last: a slow reader loses the oldest, it never holds the worker up
        self.node
            .create_topic(
                &name,
                MessageTypeName::new(dem_msgs::PACKAGE, ty),
                &qos(256),
            )
            .map_err(|e| anyhow!("creating DDS topic rt/dem/{worker}/sim/{topic}: {e:?}"))
    }

    /// The link's heartbeat topic of worker `worker` ([`LINK_HEARTBEAT`]).
    pub fn link_heartbeat_topic(
        &mut self,
        worker: &str,
    ) -> Result<ros2_client::dds::rustdds::Topic> {
        let name = Self::name(worker, LINK_HEARTBEAT)?;
        self.node
            .create_topic(
                &name,
                MessageTypeName::new(dem_msgs::PACKAGE, "JobProgress"),
                &qos(8),
            )
            .map_err(|e| anyhow!("creating DDS topic rt/dem/{worker}/{LINK_HEARTBEAT}: {e:?}"))
    }

    /// The heartbeat/progress topic of worker `worker`.
    pub fn progress_topic(&mut self, worker: &str) -> Result<ros2_client::dds::rustdds::Topic> {
        let name = Self::name(worker, PROGRESS)?;
        self.node
            .create_topic(
                &name,
                MessageTypeName::new(dem_msgs::PACKAGE, "JobProgress"),
                &qos(8),
            )
            .map_err(|e| anyhow!("creating DDS topic rt/dem/{worker}/{PROGRESS}: {e:?}"))
    }
}

/// The spec of a [`KIND_CANCEL`] request: `{"cancel": ID, "reason": TEXT}`.
pub fn cancel_spec(target: u64, reason: &str) -> String {
    serde_json::json!({ "cancel": target, "reason": reason }).to_string()
}

/// Reads a [`KIND_CANCEL`] spec: (the job to cancel, 0 for any; the reason).
pub fn parse_cancel(spec: &str) -> Result<(u64, String)> {
    let v: serde_json::Value =
        serde_json::from_str(spec).with_context(|| format!("cancel spec {spec:?}: not JSON"))?;
    let target = v["cancel"].as_u64().ok_or_else(|| {
        anyhow!("cancel spec field `cancel`: a job id (0..=2^64-1, 0 for any) is required ({spec})")
    })?;
    let reason = v["reason"]
        .as_str()
        .unwrap_or("no reason given")
        .to_string();
    Ok((target, reason))
}

/// The servo of a job, from the JSON of [`WorkRequest::servo`].
pub fn parse_servo(text: &str) -> Result<dem_orchestrator::worker::ServoArgs> {
    let v: serde_json::Value =
        serde_json::from_str(text).with_context(|| format!("servo {text:?}: not JSON"))?;
    let num = |k: &str| {
        v[k].as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| anyhow!("servo field `{k}`: a finite number is required ({text})"))
    };
    Ok(dem_orchestrator::worker::ServoArgs {
        law: v["law"]
            .as_str()
            .ok_or_else(|| anyhow!("servo field `law`: a string is required ({text})"))?
            .to_string(),
        modulus: num("modulus")?,
        relax_time: num("relax_time")?,
        max_rate: num("max_rate")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn store(bytes: &[u8]) -> (FileRef, HashMap<String, Arc<Vec<u8>>>) {
        let d = digest(bytes);
        let f = FileRef {
            path: "x".into(),
            digest: d.clone(),
            len: bytes.len() as u64,
        };
        (f, HashMap::from([(d, Arc::new(bytes.to_vec()))]))
    }

    #[test]
    fn chunks_reassemble_and_are_checked() {
        let bytes: Vec<u8> = (0..(2 * CHUNK + 17)).map(|i| (i * 7 % 251) as u8).collect();
        let (f, files) = store(&bytes);
        assert_eq!(chunk_count(bytes.len(), CHUNK), 3);
        let mut out = Vec::new();
        for index in 0..3 {
            let r = chunk_reply(
                &ChunkRequest {
                    digest: f.digest.clone(),
                    index,
                    chunk_size: CHUNK as u32,
                },
                &files,
            );
            check_chunk(&f, index, CHUNK, &r).unwrap();
            out.extend_from_slice(&r.data);
        }
        assert_eq!(out, bytes);
        // a corrupted chunk, a wrong length, an unknown digest, an index out of range
        let mut r = chunk_reply(
            &ChunkRequest {
                digest: f.digest.clone(),
                index: 1,
                chunk_size: CHUNK as u32,
            },
            &files,
        );
        r.data[5] ^= 1;
        let e = check_chunk(&f, 1, CHUNK, &r).unwrap_err().to_string();
        assert!(e.contains("checksum"), "{e}");
        let mut g = f.clone();
        g.len += 1;
        let r = chunk_reply(
            &ChunkRequest {
                digest: f.digest.clone(),
                index: 0,
                chunk_size: CHUNK as u32,
            },
            &files,
        );
        assert!(check_chunk(&g, 0, CHUNK, &r).is_err());
        let r = chunk_reply(
            &ChunkRequest {
                digest: "00".into(),
                index: 0,
                chunk_size: CHUNK as u32,
            },
            &files,
        );
        assert!(r.error.contains("no file"), "{r:?}");
        let r = chunk_reply(
            &ChunkRequest {
                digest: f.digest.clone(),
                index: 3,
                chunk_size: CHUNK as u32,
            },
            &files,
        );
        assert!(!r.error.is_empty());
        // an empty file is one empty chunk
        let (f0, files0) = store(b"");
        let r = chunk_reply(
            &ChunkRequest {
                digest: f0.digest.clone(),
                index: 0,
                chunk_size: CHUNK as u32,
            },
            &files0,
        );
        check_chunk(&f0, 0, CHUNK, &r).unwrap();
    }

    #[test]
    fn servo_json_round_trips_exactly() {
        let s = dem_orchestrator::worker::ServoArgs {
            law: "pi".into(),
            modulus: 0.1 + 0.2,
            relax_time: 1.0 / 3.0,
            max_rate: 5e-4 / 7.0,
        };
        let text = serde_json::json!({
            "law": s.law, "modulus": s.modulus, "relax_time": s.relax_time, "max_rate": s.max_rate
        })
        .to_string();
        assert_eq!(parse_servo(&text).unwrap(), s);
        let e = parse_servo(r#"{"law":"pi","modulus":1}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("relax_time"), "{e}");
    }
}

/// File transfers over real DDS, in one process. Run inside a network namespace of its own
/// (`unshare -n`, with `lo` up and multicast routed on it), by hand:
/// `unshare -n sh -c "ip link set lo up; ip route add 224.0.0.0/4 dev lo; TEST_BINARY --ignored"`.
#[cfg(test)]
mod dds_tests {
    use super::*;

    #[test]
    #[ignore = "needs a network namespace of its own (see the module)"]
    fn files_cross_dds_in_chunks() {
        let domain = 11;
        let mut a = Dds::new(domain, "/dem/t", "a").unwrap();
        let mut b = Dds::new(domain, "/dem/t", "b").unwrap();
        let server = a.chunk_server("tw", CHECKPOINTS).unwrap();
        let client = b.chunk_client("tw", CHECKPOINTS).unwrap();
        let mut files = HashMap::new();
        let sizes = [10usize, 1_000, 3_000, 70_000, 300_000, 1_200_000];
        let mut refs = Vec::new();
        for (k, n) in sizes.iter().enumerate() {
            let bytes: Vec<u8> = (0..*n).map(|i| ((i * 31 + k) % 253) as u8).collect();
            let d = digest(&bytes);
            refs.push(FileRef {
                path: format!("f{k}"),
                digest: d.clone(),
                len: *n as u64,
            });
            files.insert(d, Arc::new(bytes));
        }
        for f in &refs {
            let t0 = Instant::now();
            let got = fetch(&client, f, Duration::from_secs(30), &mut || {
                while let Some((id, req)) =
                    server.receive_request().map_err(|e| anyhow!("{e:?}"))?
                {
                    server
                        .send_response(id, chunk_reply(&req, &files))
                        .map_err(|e| anyhow!("{e:?}"))?;
                }
                Ok(())
            })
            .unwrap();
            assert_eq!(got.len() as u64, f.len);
            eprintln!(
                "{} bytes in {} chunks of {}: {:.1} ms",
                f.len,
                chunk_count(f.len as usize, chunk_size()),
                chunk_size(),
                t0.elapsed().as_secs_f64() * 1e3
            );
        }
    }
}
