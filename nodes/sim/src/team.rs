//! A persistent team of threads for the time step's parallel passes.
//!
//! A step has three parallel passes (kick and drift, contact forces, force combination and
//! kick), each a few tens of microseconds long at a few thousand disks. Handed to a rayon pool,
//! every pass wakes the idle threads, and a thread that fell asleep while waiting for the slower
//! half of the previous pass takes longer to wake than the pass lasts: measured on 2 vCPUs, the
//! 2-thread step was then 0.9-1.5x the 1-thread one. A [`Team`] keeps its threads spinning
//! between passes instead, so that a pass costs one cache-line handshake.
//!
//! [`Team::for_each_part`] runs a closure on every part of a slice of work items and returns
//! when all are done. Thread `t` of `T` first works through its own contiguous share of the
//! parts, the `t`-th of `T` equal shares ([`share_start`]), so that in every pass of a step the
//! same disks and pairs stay in the same core's cache; a thread that is done with its share
//! then takes parts from the back of the others' shares, but leaves an owner that has begun
//! its last part (the owner starts it soon, and runs it on the core that holds its data). A
//! thread that the operating system has not scheduled (the machine may be shared) thus leaves
//! its whole share to the others instead of holding them up, and the caller never waits for a
//! member that has not started. Which thread runs a part never changes what the part
//! computes, so results do not depend on the team size. A member that
//! found no work for [`SPIN`] spins, then yields for [`YIELD`], then sleeps until the next job:
//! an idle team costs no CPU.
//!
//! A team made with [`Team::pinned`] binds thread `t` to core `t mod cores` (the leader, the
//! thread that calls [`Team::for_each_part`], to the first core, from its first job on), so
//! that the operating system never moves a thread, and the cache it warmed, to the other core.

use std::cell::{Cell, UnsafeCell};
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long an idle member spins before it starts yielding.
pub const SPIN: Duration = Duration::from_micros(50);
/// How long an idle member yields before it sleeps.
pub const YIELD: Duration = Duration::from_micros(500);

/// The job of one pass, as the members see it: a closure, called with the thread's index in
/// the team (0 for the caller), that claims and runs parts until none is left.
type Job = *const (dyn Fn(usize) + Sync);

/// Bit of [`Shared::state`] set by the leader when the current job takes no more members.
const CLOSED: u64 = 1 << 63;

struct Shared {
    /// Incremented by the leader for each job (and once to stop).
    epoch: AtomicU64,
    /// Members working on the current job, plus [`CLOSED`] once the leader has closed it. A
    /// member joins by incrementing it and reads the job only if the job was not closed; the
    /// leader returns only when the job is closed and no member is working on it.
    state: AtomicU64,
    /// The current job. Written by the leader only while the previous job is closed and has
    /// no member working on it.
    job: UnsafeCell<Option<Job>>,
    stop: AtomicBool,
    panicked: Mutex<Option<Box<dyn std::any::Any + Send>>>,
    sleepers: AtomicUsize,
    bed: Mutex<()>,
    wake: Condvar,
}

// SAFETY: `job` is accessed under the protocol of `state` described on the fields; every other
// field is thread-safe.
unsafe impl Sync for Shared {}
// SAFETY: the raw job pointer is only dereferenced while the leader keeps the closure alive.
unsafe impl Send for Shared {}

/// The first part of thread `t`'s share of `parts` parts in a team of `threads`: thread `t`
/// starts with parts `share_start(t) .. share_start(t + 1)` (see the module doc). The same
/// fraction in every pass, so that a caller can lay its data out to match.
pub fn share_start(t: usize, parts: usize, threads: usize) -> usize {
    t * parts / threads.max(1)
}

/// The unclaimed parts `front..back` of one thread's share, alone in a cache line. The owner
/// claims from the front; another thread takes from the back, and leaves the owner its last
/// part once the owner has begun: the owner starts it within a part's time, while the thief
/// would run it on a core whose cache does not hold its data (measured on 2 vCPUs: such a part
/// took 1.4 times as long). An owner that has not begun (a thread the operating system has not
/// scheduled yet) gives up its whole share.
#[repr(align(128))]
struct Share {
    /// `front` in the low 32 bits, `back` in the high ones.
    range: AtomicU64,
    /// The share's first part.
    start: u32,
}

impl Share {
    fn new(start: usize, end: usize) -> Self {
        // part counts are far below 2^32 (a pass has at most thousands of parts)
        let (start, end) = (start as u32, end as u32);
        Share {
            range: AtomicU64::new(Self::pack(start, end)),
            start,
        }
    }

    fn pack(front: u32, back: u32) -> u64 {
        (u64::from(back) << 32) | u64::from(front)
    }

    fn unpack(v: u64) -> (u32, u32) {
        (v as u32, (v >> 32) as u32)
    }

    /// The owner's next part, if any is left.
    fn claim_front(&self) -> Option<usize> {
        let mut v = self.range.load(Ordering::Relaxed);
        loop {
            let (front, back) = Self::unpack(v);
            if front >= back {
                return None;
            }
            match self.range.compare_exchange_weak(
                v,
                Self::pack(front + 1, back),
                Ordering::Relaxed,
                Ordering::Relaxed,
            ) {
                Ok(_) => return Some(front as usize),
                Err(now) => v = now,
            }
        }
    }

    /// A part from the back for another thread: none if the share is empty, or down to its
    /// last part while the owner has begun.
    fn steal_back(&self) -> Option<usize> {
        let mut v = self.range.load(Ordering::Relaxed);
        loop {
            let (front, back) = Self::unpack(v);
            let keep = u32::from(front != self.start);
            if back <= front + keep {
                return None;
            }
            match self.range.compare_exchange_weak(
                v,
                Self::pack(front, back - 1),
                Ordering::Relaxed,
                Ordering::Relaxed,
            ) {
                Ok(_) => return Some(back as usize - 1),
                Err(now) => v = now,
            }
        }
    }
}

/// The start of the parts of a job, shared by its threads (each part reached by one thread
/// only, see [`Team::for_each_part`]).
struct PartsBase<P>(*mut P);

impl<P> PartsBase<P> {
    /// Part `k` (the caller keeps `k` in bounds and hands each part to one thread).
    fn at(&self, k: usize) -> *mut P {
        self.0.wrapping_add(k)
    }
}

// SAFETY: the pointer is only turned into `&mut P` for parts claimed exactly once, on the
// thread that claimed them, while the slice is borrowed by `for_each_part`; `P: Send` lets a
// part move to another thread.
unsafe impl<P: Send> Sync for PartsBase<P> {}

/// A fixed team of threads (see the module doc). The thread that calls
/// [`Team::for_each_part`] leads the job and works on it too.
pub struct Team {
    shared: Arc<Shared>,
    members: Vec<JoinHandle<()>>,
    /// Held while a job runs: a second caller (an engine clone on another thread) runs its job
    /// alone instead of interleaving with the first.
    busy: Mutex<()>,
    /// The core the leader binds itself to, for a pinned team.
    leader_core: Option<core_affinity::CoreId>,
    /// Threads whose binding the operating system refused (they run unbound).
    unbound: Arc<AtomicUsize>,
}

thread_local! {
    /// The core a pinned team last tried to bind this thread to (bound or refused), if any.
    static BOUND_TO: Cell<Option<usize>> = const { Cell::new(None) };
}

/// Binds the calling thread to `core`; false if the operating system refused (not tried
/// again for this thread and core).
fn bind(core: core_affinity::CoreId) -> bool {
    BOUND_TO.with(|b| b.set(Some(core.id)));
    core_affinity::set_for_current(core)
}

impl std::fmt::Debug for Team {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Team").field("size", &self.size()).finish()
    }
}

impl Team {
    /// A team of `size` threads (at least 1): `size - 1` new threads plus the caller.
    pub fn new(size: usize) -> std::io::Result<Self> {
        Self::start(size, None)
    }

    /// A team of `size` threads bound to cores: member `t` to core `t mod cores`, the leader
    /// (whichever thread calls [`Team::for_each_part`]) to the first core when it leads its
    /// first job; it stays bound afterwards. An error if the cores cannot be listed; a thread
    /// whose binding is refused runs unbound ([`Team::unbound_threads`]).
    pub fn pinned(size: usize) -> std::io::Result<Self> {
        let cores = core_affinity::get_core_ids()
            .filter(|c| !c.is_empty())
            .ok_or_else(|| std::io::Error::other("the cores of this machine cannot be listed"))?;
        Self::start(size, Some(cores))
    }

    fn start(size: usize, cores: Option<Vec<core_affinity::CoreId>>) -> std::io::Result<Self> {
        let unbound = Arc::new(AtomicUsize::new(0));
        let shared = Arc::new(Shared {
            epoch: AtomicU64::new(0),
            state: AtomicU64::new(CLOSED),
            job: UnsafeCell::new(None),
            stop: AtomicBool::new(false),
            panicked: Mutex::new(None),
            sleepers: AtomicUsize::new(0),
            bed: Mutex::new(()),
            wake: Condvar::new(),
        });
        let mut members = Vec::new();
        for index in 1..size.max(1) {
            let shared = Arc::clone(&shared);
            let core = cores.as_ref().map(|c| c[index % c.len()]);
            let unbound = Arc::clone(&unbound);
            members.push(
                std::thread::Builder::new()
                    .name(format!("dem-team-{index}"))
                    .spawn(move || {
                        if let Some(core) = core
                            && !bind(core)
                        {
                            unbound.fetch_add(1, Ordering::Relaxed);
                        }
                        member(&shared, index)
                    })?,
            );
        }
        Ok(Team {
            shared,
            members,
            busy: Mutex::new(()),
            leader_core: cores.map(|c| c[0]),
            unbound,
        })
    }

    /// Whether the team binds its threads to cores ([`Team::pinned`]).
    pub fn is_pinned(&self) -> bool {
        self.leader_core.is_some()
    }

    /// Threads of a pinned team that the operating system refused to bind (so far: the
    /// leader is bound at its first job).
    pub fn unbound_threads(&self) -> usize {
        self.unbound.load(Ordering::Relaxed)
    }

    /// Number of threads, the caller included.
    pub fn size(&self) -> usize {
        self.members.len() + 1
    }

    /// Calls `work(k, &mut parts[k])` once for every part, on whichever thread of the team
    /// claims it (see the module doc), and returns when all calls have returned. A panic in any
    /// call is re-raised here.
    pub fn for_each_part<P: Send>(&self, parts: &mut [P], work: impl Fn(usize, &mut P) + Sync) {
        let size = self.size();
        let count = parts.len();
        let shares: Vec<Share> = (0..size)
            .map(|t| Share::new(share_start(t, count, size), share_start(t + 1, count, size)))
            .collect();
        let base = PartsBase(parts.as_mut_ptr());
        let claim_and_run = |me: usize| {
            let run = |k: usize| {
                // SAFETY: `k < count`, every part is claimed by exactly one thread (`Share`),
                // and `parts` outlives the job: this function returns only once every thread
                // has left it.
                let part = unsafe { &mut *base.at(k) };
                work(k, part);
            };
            while let Some(k) = shares[me].claim_front() {
                run(k);
            }
            for t in (me + 1..size).chain(0..me) {
                while let Some(k) = shares[t].steal_back() {
                    run(k);
                }
            }
        };
        match self.busy.try_lock() {
            Ok(_guard) if size > 1 && count > 1 => self.lead(&claim_and_run),
            // one thread, one part, or the team busy with another caller's job: run it here
            _ => {
                for (k, part) in parts.iter_mut().enumerate() {
                    work(k, part);
                }
            }
        }
    }

    /// Runs `job(me, next)` once on every thread `me` of the team that joins (the caller, 0,
    /// always does)
    /// and returns when all have left it, for a pass of `parts` parts whose work depends on
    /// other parts: `next()` hands the calling thread its next part, each part to one thread,
    /// the shares and the taking from other shares as in [`Team::for_each_part`] (`None`: no
    /// part left to claim). The job may go on after `next()` returns `None` (for work that
    /// waits on parts other threads claimed): by then every part has been claimed, or is left
    /// to its owner, a thread already working on the job that claims it next. A
    /// panic in any call is re-raised here. Without the team (busy, or of one thread) the
    /// caller runs the job alone, its `next()` yielding every part in order.
    pub fn for_each_thread_claiming(
        &self,
        parts: usize,
        job: impl Fn(usize, &mut dyn FnMut() -> Option<usize>) + Sync,
    ) {
        let size = self.size();
        let shares: Vec<Share> = (0..size)
            .map(|t| Share::new(share_start(t, parts, size), share_start(t + 1, parts, size)))
            .collect();
        let on_thread = |me: usize| {
            let mut others = (me + 1..size).chain(0..me);
            let mut stealing_from = None;
            let mut next = || -> Option<usize> {
                if let Some(k) = shares[me].claim_front() {
                    return Some(k);
                }
                loop {
                    let t = match stealing_from {
                        Some(t) => t,
                        None => {
                            let t = others.next()?;
                            stealing_from = Some(t);
                            t
                        }
                    };
                    match shares[t].steal_back() {
                        Some(k) => return Some(k),
                        None => stealing_from = None,
                    }
                }
            };
            job(me, &mut next);
        };
        match self.busy.try_lock() {
            Ok(_guard) if size > 1 && parts > 0 => self.lead(&on_thread),
            _ => {
                let mut all = 0..parts;
                job(0, &mut || all.next());
            }
        }
    }

    /// Publishes `job`, works on it, closes it and waits for the members still on it.
    fn lead(&self, job: &(dyn Fn(usize) + Sync)) {
        if let Some(core) = self.leader_core
            && BOUND_TO.with(|b| b.get()) != Some(core.id)
            && !bind(core)
        {
            self.unbound.fetch_add(1, Ordering::Relaxed);
        }
        let s = &*self.shared;
        // SAFETY: only the lifetime is erased. Members call the job only after joining it
        // (`state` not CLOSED) and leave before this function returns, which it does (even
        // when `job` panics, see below) only once the job is closed and nobody is on it.
        let erased: Job = unsafe { std::mem::transmute::<&(dyn Fn(usize) + Sync), Job>(job) };
        // SAFETY: the previous job is closed with nobody on it (a member that tries to join a
        // closed job leaves without reading `job`).
        unsafe { *s.job.get() = Some(erased) };
        // reopen: wait out members that are just leaving the closed previous job
        while s
            .state
            .compare_exchange_weak(CLOSED, 0, Ordering::SeqCst, Ordering::Relaxed)
            .is_err()
        {
            std::hint::spin_loop();
        }
        s.epoch.fetch_add(1, Ordering::SeqCst);
        if s.sleepers.load(Ordering::SeqCst) > 0 {
            let _bed = s.bed.lock().unwrap_or_else(|e| e.into_inner());
            s.wake.notify_all();
        }
        let mine = catch_unwind(AssertUnwindSafe(|| job(0)));
        s.state.fetch_or(CLOSED, Ordering::SeqCst);
        let start = Instant::now();
        while s.state.load(Ordering::SeqCst) != CLOSED {
            if start.elapsed() < SPIN {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
        if let Err(p) = mine {
            resume_unwind(p);
        }
        let theirs = s.panicked.lock().unwrap_or_else(|e| e.into_inner()).take();
        if let Some(p) = theirs {
            resume_unwind(p);
        }
    }
}

impl Drop for Team {
    fn drop(&mut self) {
        let s = &*self.shared;
        s.stop.store(true, Ordering::SeqCst);
        s.epoch.fetch_add(1, Ordering::SeqCst);
        {
            let _bed = s.bed.lock().unwrap_or_else(|e| e.into_inner());
            s.wake.notify_all();
        }
        for m in self.members.drain(..) {
            // a member's panic was already re-raised on the leader
            let _ = m.join();
        }
    }
}

/// The loop of a member: wait for a new epoch, join the job if it is still open, work on it.
fn member(s: &Shared, index: usize) {
    let mut seen = 0u64;
    loop {
        let idle = Instant::now();
        let mut spins = 0u32;
        loop {
            let now = s.epoch.load(Ordering::SeqCst);
            if now != seen {
                seen = now;
                break;
            }
            spins = spins.wrapping_add(1);
            if !spins.is_multiple_of(64) {
                std::hint::spin_loop();
                continue;
            }
            let waited = idle.elapsed();
            if waited < SPIN {
                std::hint::spin_loop();
            } else if waited < SPIN + YIELD {
                std::thread::yield_now();
            } else {
                let mut bed = s.bed.lock().unwrap_or_else(|e| e.into_inner());
                s.sleepers.fetch_add(1, Ordering::SeqCst);
                while s.epoch.load(Ordering::SeqCst) == seen {
                    bed = s.wake.wait(bed).unwrap_or_else(|e| e.into_inner());
                }
                s.sleepers.fetch_sub(1, Ordering::SeqCst);
            }
        }
        if s.stop.load(Ordering::SeqCst) {
            return;
        }
        if s.state.fetch_add(1, Ordering::SeqCst) & CLOSED == 0 {
            // SAFETY: the job is open and this member is counted in `state`, so the leader
            // keeps the closure alive and does not replace it until this member leaves.
            if let Some(job) = unsafe { *s.job.get() } {
                // SAFETY: as above.
                let job = unsafe { &*job };
                if let Err(p) = catch_unwind(AssertUnwindSafe(|| job(index))) {
                    *s.panicked.lock().unwrap_or_else(|e| e.into_inner()) = Some(p);
                }
            }
        }
        s.state.fetch_sub(1, Ordering::SeqCst);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_part_is_done_once_whatever_the_team_size() {
        for size in 1..=4 {
            let team = Team::new(size).expect("spawning the team");
            for round in 0..200 {
                let mut parts: Vec<(usize, u64)> = (0..7).map(|k| (k, 0)).collect();
                team.for_each_part(&mut parts, |k, p| {
                    assert_eq!(p.0, k);
                    p.1 += (k * round) as u64 + 1;
                });
                for (k, p) in parts.iter().enumerate() {
                    assert_eq!(p.1, (k * round) as u64 + 1, "size {size} round {round}");
                }
            }
        }
    }

    /// `for_each_thread_claiming` hands every part to exactly one thread, and a thread that
    /// waits after its last claim for the parts the others claimed sees them all done (the
    /// pattern of the engine's sweep: here every thread waits for all parts).
    #[test]
    fn claiming_jobs_hand_every_part_to_one_thread_and_waiting_ends() {
        for size in 1..=4 {
            let team = Team::new(size).expect("spawning the team");
            for round in 0..200 {
                let parts = 1 + round % 9;
                let claims: Vec<AtomicU64> = (0..parts).map(|_| AtomicU64::new(0)).collect();
                let done = AtomicUsize::new(0);
                team.for_each_thread_claiming(parts, |_, next| {
                    while let Some(k) = next() {
                        claims[k].fetch_add(1, Ordering::Relaxed);
                        done.fetch_add(1, Ordering::Release);
                    }
                    while done.load(Ordering::Acquire) < parts {
                        std::hint::spin_loop();
                    }
                });
                for (k, c) in claims.iter().enumerate() {
                    assert_eq!(
                        c.load(Ordering::Relaxed),
                        1,
                        "size {size} round {round} part {k}"
                    );
                }
            }
        }
    }

    /// The cores the calling thread may run on, as Linux lists them (`0-1`, `1`).
    fn allowed_cores() -> Option<String> {
        let status = std::fs::read_to_string("/proc/thread-self/status").ok()?;
        status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .map(|v| v.trim().to_string())
    }

    #[test]
    fn a_pinned_team_binds_every_thread_to_its_core() {
        let Some(cores) = core_affinity::get_core_ids() else {
            return; // a platform that cannot list cores cannot pin either
        };
        let team = Team::pinned(2).expect("spawning the team");
        let mut seen = Vec::new();
        for _ in 0..2000 {
            let mut parts: Vec<Option<(String, Option<String>)>> = vec![None; 8];
            team.for_each_part(&mut parts, |_, p| {
                let name = std::thread::current().name().unwrap_or("").to_string();
                *p = Some((name, allowed_cores()));
            });
            seen.extend(parts.into_iter().flatten());
            if seen.iter().any(|(n, _)| n == "dem-team-1") {
                break;
            }
        }
        assert!(team.is_pinned());
        if team.unbound_threads() > 0 || allowed_cores().is_none() {
            return; // binding refused here (e.g. a restricted cpuset): nothing to check
        }
        assert!(
            seen.iter().any(|(n, _)| n == "dem-team-1"),
            "the member never joined a job"
        );
        for (name, allowed) in &seen {
            let t = if name == "dem-team-1" { 1 } else { 0 };
            let want = cores[t % cores.len()].id.to_string();
            assert_eq!(allowed.as_deref(), Some(want.as_str()), "thread {name:?}");
        }
    }

    #[test]
    fn a_team_that_slept_wakes_for_the_next_job() {
        let team = Team::new(2).expect("spawning the team");
        let mut parts = [0u32; 2];
        team.for_each_part(&mut parts, |_, p| *p += 1);
        std::thread::sleep(SPIN + YIELD + Duration::from_millis(20));
        team.for_each_part(&mut parts, |_, p| *p += 1);
        assert_eq!(parts, [2, 2]);
    }

    #[test]
    fn a_panic_in_a_member_reaches_the_caller_and_the_team_stays_usable() {
        let team = Team::new(2).expect("spawning the team");
        let mut parts = [0u32; 2];
        let caught = catch_unwind(AssertUnwindSafe(|| {
            team.for_each_part(&mut parts, |k, _| {
                if k == 1 {
                    panic!("part 1 fails");
                }
            })
        }));
        assert!(caught.is_err());
        team.for_each_part(&mut parts, |_, p| *p += 1);
        assert_eq!(parts, [1, 1]);
    }

    #[test]
    fn two_callers_sharing_a_team_both_finish() {
        let team = Arc::new(Team::new(2).expect("spawning the team"));
        let handles: Vec<_> = (0..2)
            .map(|_| {
                let team = Arc::clone(&team);
                std::thread::spawn(move || {
                    let mut total = 0u64;
                    for _ in 0..500 {
                        let mut parts = [1u64, 2, 3];
                        team.for_each_part(&mut parts, |_, p| *p *= 2);
                        total += parts.iter().sum::<u64>();
                    }
                    total
                })
            })
            .collect();
        for h in handles {
            assert_eq!(h.join().expect("caller"), 500 * 12);
        }
    }

    /// Parts of uneven length, so that threads finish their shares at different times and
    /// take parts from each other's backs: each part still runs exactly once.
    #[test]
    fn uneven_parts_taken_from_either_end_run_exactly_once() {
        for size in 2..=4 {
            let team = Team::new(size).expect("spawning the team");
            for round in 0..100u64 {
                let count = 3 + (round as usize * 7) % 40;
                let mut runs = vec![0u32; count];
                team.for_each_part(&mut runs, |k, r| {
                    // 0-40 us of spinning, varying with the part and the round
                    let spin = Duration::from_micros((k as u64 * 13 + round * 7) % 41);
                    let start = Instant::now();
                    while start.elapsed() < spin {
                        std::hint::spin_loop();
                    }
                    *r += 1;
                });
                assert!(
                    runs.iter().all(|&r| r == 1),
                    "size {size}, round {round}: {runs:?}"
                );
            }
        }
    }

    #[test]
    fn a_share_hands_out_its_parts_once_from_either_end() {
        let share = Share::new(3, 7);
        assert_eq!(share.claim_front(), Some(3));
        // the owner has begun: a thief leaves it the last part
        assert_eq!(share.steal_back(), Some(6));
        assert_eq!(share.steal_back(), Some(5));
        assert_eq!(share.steal_back(), None);
        assert_eq!(share.claim_front(), Some(4));
        assert_eq!(share.claim_front(), None);
        assert_eq!(share.steal_back(), None);
        // an owner that has not begun gives up the whole share, from the back
        let idle = Share::new(0, 3);
        let stolen: Vec<_> = std::iter::from_fn(|| idle.steal_back()).collect();
        assert_eq!(stolen, vec![2, 1, 0]);
        assert_eq!(idle.claim_front(), None);
        assert_eq!(Share::new(5, 5).claim_front(), None);
    }

    /// The member's first part waits until the leader, done with its own share, has taken
    /// what it may from the member's: the two from the back, not the member's last one.
    #[test]
    fn a_thief_leaves_a_busy_owner_its_last_part() {
        use std::sync::atomic::AtomicBool;
        let team = Team::new(2).expect("spawning the team");
        let leader = std::thread::current().id();
        let started_4 = AtomicBool::new(false);
        let done: Vec<AtomicBool> = (0..8).map(|_| AtomicBool::new(false)).collect();
        let wait_for = |what: &dyn Fn() -> bool| {
            let start = Instant::now();
            while !what() {
                assert!(start.elapsed() < Duration::from_secs(20), "waited too long");
                std::thread::yield_now();
            }
        };
        let mut ran_by: Vec<Option<std::thread::ThreadId>> = vec![None; 8];
        team.for_each_part(&mut ran_by, |k, who| {
            *who = Some(std::thread::current().id());
            match k {
                // the member has begun its share before the leader is done with its own
                0 => wait_for(&|| started_4.load(Ordering::SeqCst)),
                4 => {
                    started_4.store(true, Ordering::SeqCst);
                    wait_for(&|| done[6].load(Ordering::SeqCst) && done[7].load(Ordering::SeqCst));
                }
                _ => {}
            }
            done[k].store(true, Ordering::SeqCst);
        });
        let by_leader: Vec<bool> = ran_by.iter().map(|w| *w == Some(leader)).collect();
        assert_eq!(
            by_leader,
            vec![true, true, true, true, false, false, true, true],
            "parts 0-3 by the leader, 4-5 by the member, 6-7 taken by the leader"
        );
    }
}
