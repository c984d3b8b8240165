//! The campaign journal: the state of every campaign job, rewritten atomically (temporary file,
//! fsync, rename; a checksummed envelope) after every change, so a campaign resumes after the
//! orchestrator, a worker or the machine dies without redoing a finished job.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

/// Envelope kind of the journal file.
pub const JOURNAL_KIND: &str = "campaign_journal";

/// State of a campaign job.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Dispatched to a worker (a job found running on resume is run again).
    Running,
    /// Finished with its criteria met.
    Done,
    /// Finished without meeting its criteria within budget (reported, never averaged in).
    NotConverged,
    /// Failed for a reason a retry would not change (or out of retries).
    Failed,
}

impl Status {
    /// Whether the job is finished (it is never run again).
    pub fn finished(self) -> bool {
        !matches!(self, Status::Running)
    }
}

/// One dispatch of a job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Attempt {
    /// Orchestrator session (1 for the first run, +1 per resume).
    pub session: u32,
    /// Worker index.
    pub worker: usize,
    /// How it ended: `done`, `not_converged`, `failed: ...`, `worker died: ...`, or `running`.
    pub outcome: String,
}

/// A job's journal entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    /// Current state.
    pub status: Status,
    /// Every dispatch so far.
    pub attempts: Vec<Attempt>,
    /// The simulator's detail of the last finished attempt.
    pub detail: Option<serde_json::Value>,
}

/// The journal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Journal {
    /// Digest of the resolved campaign: a journal is only resumed by the same campaign.
    pub campaign_digest: String,
    /// Sessions so far (the current one included).
    pub sessions: u32,
    /// Entries by job id.
    pub entries: BTreeMap<String, Entry>,
}

impl Journal {
    /// A new journal, or the one in `path` for a resume (same campaign only). Opening one
    /// counts a new session; jobs found running are re-queued.
    pub fn open(path: &Path, campaign_digest: &str) -> Result<Journal> {
        let mut j = if path.exists() {
            let j: Journal = dem_sim::checkpoint::load(path, JOURNAL_KIND)
                .with_context(|| format!("reading the journal {}", path.display()))?;
            if j.campaign_digest != campaign_digest {
                bail!(
                    "{} belongs to a different campaign (digest {} vs {}): use another output \
                     directory, or remove it to start over",
                    path.display(),
                    j.campaign_digest,
                    campaign_digest
                );
            }
            j
        } else {
            Journal {
                campaign_digest: campaign_digest.to_string(),
                sessions: 0,
                entries: BTreeMap::new(),
            }
        };
        j.sessions += 1;
        for e in j.entries.values_mut() {
            if e.status == Status::Running
                && let Some(a) = e.attempts.last_mut()
            {
                a.outcome = "interrupted (re-queued on resume)".into();
            }
        }
        Ok(j)
    }

    /// Forgets every job whose id starts with `prefix` (`probe_`, `probe_p1_`, `hold_p0`, ...):
    /// they run again, and jobs that depend on them keep their results. Returns how many.
    pub fn forget(&mut self, prefix: &str) -> usize {
        let before = self.entries.len();
        self.entries.retain(|id, _| !id.starts_with(prefix));
        before - self.entries.len()
    }

    /// Writes the journal atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        dem_sim::checkpoint::save(path, self, JOURNAL_KIND)
            .with_context(|| format!("writing the journal {}", path.display()))
    }

    /// The status of a job (`None`: never dispatched, or interrupted and re-queued).
    pub fn status(&self, id: &str) -> Option<Status> {
        self.entries
            .get(id)
            .map(|e| e.status)
            .filter(|s| s.finished() || self.is_running_now(id))
    }

    fn is_running_now(&self, id: &str) -> bool {
        self.entries.get(id).is_some_and(|e| {
            e.status == Status::Running
                && e.attempts
                    .last()
                    .is_some_and(|a| a.session == self.sessions && a.outcome == "running")
        })
    }

    /// Records a dispatch.
    pub fn start(&mut self, id: &str, worker: usize) {
        let session = self.sessions;
        let e = self.entries.entry(id.to_string()).or_insert(Entry {
            status: Status::Running,
            attempts: Vec::new(),
            detail: None,
        });
        e.status = Status::Running;
        e.attempts.push(Attempt {
            session,
            worker,
            outcome: "running".into(),
        });
    }

    /// Records the end of the running attempt of `id`.
    pub fn finish(
        &mut self,
        id: &str,
        status: Status,
        outcome: &str,
        detail: Option<serde_json::Value>,
    ) {
        if let Some(e) = self.entries.get_mut(id) {
            e.status = status;
            if let Some(a) = e.attempts.last_mut() {
                a.outcome = outcome.to_string();
            }
            if detail.is_some() {
                e.detail = detail;
            }
        }
    }

    /// Detail of a finished job.
    pub fn detail(&self, id: &str) -> Option<&serde_json::Value> {
        self.entries
            .get(id)
            .filter(|e| e.status.finished())
            .and_then(|e| e.detail.as_ref())
    }

    /// Attempts that ended with the worker dying, for `id`.
    pub fn deaths(&self, id: &str) -> usize {
        self.entries.get(id).map_or(0, |e| {
            e.attempts
                .iter()
                .filter(|a| a.outcome.starts_with("worker died"))
                .count()
        })
    }
}
