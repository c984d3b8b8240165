//! Trivially parallel compute loops: the ceiling against which the engine's parallel speed-up
//! is judged. Each loop splits a fixed amount of work evenly over its threads; the threads
//! share nothing and never wait for each other.
//!
//! - `sqrt`: a sum of square roots (scalar divide-unit work, no memory traffic);
//! - `fma`: eight independent chains of 256-bit fused multiply-adds per thread, registers
//!   only (AVX2 and FMA where the CPU has them, else the same arithmetic in scalar code): the
//!   kind of wide floating-point work the engine's vector loops do, which on some machines
//!   slows a core when its neighbour runs it too.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// One of the loops.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    Sqrt,
    Fma,
}

impl Kernel {
    pub const ALL: [Kernel; 2] = [Kernel::Sqrt, Kernel::Fma];

    pub fn name(self) -> &'static str {
        match self {
            Kernel::Sqrt => "sqrt",
            Kernel::Fma => "fma",
        }
    }

    /// Runs `units` units of work on one thread; returns a value that depends on all of it.
    fn work(self, first: u64, units: u64) -> f64 {
        match self {
            Kernel::Sqrt => (first..first + units).map(|i| (i as f64).sqrt()).sum(),
            Kernel::Fma => fma_chains(units, first as f64),
        }
    }

    /// Seconds that `units` units of work take split evenly over `threads` new threads, and
    /// their result: from the first thread's start to the last one's end, the threads having
    /// all been spinning at a common start line (so that the time is the work's, not that of
    /// waking a sleeping core).
    pub fn time(self, threads: usize, units: u64) -> std::io::Result<(f64, f64)> {
        let threads = threads.max(1);
        let ready = AtomicUsize::new(0);
        let runs: Vec<std::io::Result<(Instant, Instant, f64)>> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..threads as u64)
                .map(|t| {
                    let ready = &ready;
                    std::thread::Builder::new().spawn_scoped(scope, move || {
                        ready.fetch_add(1, Ordering::SeqCst);
                        while ready.load(Ordering::SeqCst) < threads {
                            std::hint::spin_loop();
                        }
                        let n = threads as u64;
                        let (a, b) = (units * t / n, units * (t + 1) / n);
                        let start = Instant::now();
                        let sum = self.work(a, b - a);
                        (start, Instant::now(), sum)
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h?.join()
                        .map_err(|_| std::io::Error::other("a loop thread panicked"))
                })
                .collect()
        });
        let runs = runs.into_iter().collect::<std::io::Result<Vec<_>>>()?;
        let first = runs.iter().map(|r| r.0).min();
        let last = runs.iter().map(|r| r.1).max();
        let seconds = match (first, last) {
            (Some(a), Some(b)) => b.duration_since(a).as_secs_f64(),
            _ => 0.0,
        };
        Ok((
            seconds,
            std::hint::black_box(runs.iter().map(|r| r.2).sum()),
        ))
    }

    /// Units of work that one thread does in about `seconds`.
    pub fn units_for(self, seconds: f64) -> std::io::Result<u64> {
        let mut units = 1u64 << 14;
        loop {
            let (t, _) = self.time(1, units)?;
            if t >= 1e-3 || units >= 1 << 40 {
                return Ok(((units as f64 * seconds / t.max(1e-9)) as u64).max(1));
            }
            units *= 4;
        }
    }
}

/// The shape of a lock-step run of a loop ([`lockstep_time`]).
#[derive(Debug, Clone, Copy)]
pub struct LockstepShape {
    /// Equal parts of each step (each one part of the team's job; at least 1 is used).
    pub parts: usize,
    /// Units of the loop's work per step ([`Kernel::units_for`]).
    pub units: u64,
    /// Steps to run.
    pub steps: u64,
}

/// The loop in lock step, as a time-stepping engine runs: `shape.steps` steps of `shape.units`
/// units each, every step one job of `shape.parts` equal parts on `team` (which returns when
/// all its parts are done, as the engine's sweep does), or on the calling thread without a
/// team. Returns the seconds and a value that depends on all the work.
pub fn lockstep_time(
    kernel: Kernel,
    team: Option<&dem_sim::team::Team>,
    shape: LockstepShape,
) -> (f64, f64) {
    let LockstepShape {
        parts,
        units,
        steps,
    } = shape;
    let parts = parts.max(1) as u64;
    let mut sums = vec![0.0f64; parts as usize];
    let start = Instant::now();
    for step in 0..steps {
        let first = step * units;
        let part = |k: usize, sum: &mut f64| {
            let k = k as u64;
            let (a, b) = (units * k / parts, units * (k + 1) / parts);
            *sum += kernel.work(first + a, b - a);
        };
        match team {
            Some(team) => team.for_each_part(&mut sums, part),
            None => sums.iter_mut().enumerate().for_each(|(k, s)| part(k, s)),
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    (seconds, std::hint::black_box(sums.iter().sum()))
}

/// Eight independent chains `x <- x m + c` of four lanes each, `rounds` times; the sum of
/// every lane at the end.
fn fma_chains(rounds: u64, seed: f64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        return unsafe { fma_chains_avx2(rounds, seed) };
    }
    let (m, c) = (0.999_999, 1e-6);
    let mut x = [seed; 32];
    for _ in 0..rounds {
        for v in &mut x {
            *v = v.mul_add(m, c);
        }
    }
    x.iter().sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fma_chains_avx2(rounds: u64, seed: f64) -> f64 {
    use std::arch::x86_64::*;
    let (m, c) = (_mm256_set1_pd(0.999_999), _mm256_set1_pd(1e-6));
    let mut x = [_mm256_set1_pd(seed); 8];
    for _ in 0..rounds {
        for v in &mut x {
            *v = _mm256_fmadd_pd(*v, m, c);
        }
    }
    let mut lanes = [0.0f64; 4];
    let mut sum = 0.0;
    for v in x {
        // SAFETY: `lanes` holds four f64, the width of one register; unaligned store.
        unsafe { _mm256_storeu_pd(lanes.as_mut_ptr(), v) };
        sum += lanes.iter().sum::<f64>();
    }
    sum
}

/// The loops' times on 1 thread and on N, added up over many short slices taken between the
/// engine's blocks, so that the loops meet the same slow and fast phases of a shared machine
/// as the engine. The loops run on threads of their own, never on one that led a pinned team
/// (it stays bound to the team's first core).
#[derive(Debug)]
pub struct InRun {
    threads: usize,
    /// Per kernel: units per slice, seconds on 1 thread, seconds on N threads.
    slices: Vec<(Kernel, u64, f64, f64)>,
}

impl InRun {
    /// Slices that take about `seconds` each on one thread, for `threads` threads against 1.
    pub fn new(threads: usize, seconds: f64) -> std::io::Result<Self> {
        let slices = Kernel::ALL
            .iter()
            .map(|&k| Ok((k, k.units_for(seconds)?, 0.0, 0.0)))
            .collect::<std::io::Result<_>>()?;
        Ok(InRun { threads, slices })
    }

    /// Times one slice of every loop on 1 and on N threads.
    pub fn take_slice(&mut self) -> std::io::Result<()> {
        for (kernel, units, t1, tn) in &mut self.slices {
            *t1 += kernel.time(1, *units)?.0;
            *tn += kernel.time(self.threads, *units)?.0;
        }
        Ok(())
    }

    /// Per kernel: its name and its speed-up (total 1-thread time / total N-thread time).
    pub fn speedups(&self) -> Vec<(&'static str, f64)> {
        self.slices
            .iter()
            .map(|&(k, _, t1, tn)| (k.name(), t1 / tn))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_threads_share_out_all_the_work_and_nothing_twice() {
        let units = 100_003;
        let (_, one) = Kernel::Sqrt.time(1, units).unwrap();
        let exact: f64 = (0..units).map(|i| (i as f64).sqrt()).sum();
        assert!(
            (one - exact).abs() <= 1e-12 * exact,
            "{one} against {exact}"
        );
        for threads in [2, 3, 7] {
            let (seconds, sum) = Kernel::Sqrt.time(threads, units).unwrap();
            assert!(seconds > 0.0);
            assert!(
                (sum - exact).abs() <= 1e-9 * exact,
                "{threads} threads: {sum}"
            );
        }
    }

    /// Steps of 1000 units in 16 parts.
    fn shape(steps: u64) -> LockstepShape {
        LockstepShape {
            parts: 16,
            units: 1000,
            steps,
        }
    }

    #[test]
    fn the_lockstep_loop_does_every_step_once_on_a_team_as_alone() {
        let team = dem_sim::team::Team::new(2).expect("a team of 2");
        for kernel in [Kernel::Sqrt, Kernel::Fma] {
            let (_, alone) = lockstep_time(kernel, None, shape(50));
            let (_, teamed) = lockstep_time(kernel, Some(&team), shape(50));
            assert_eq!(alone.to_bits(), teamed.to_bits(), "{}", kernel.name());
        }
        // the sum of square roots of 0..50000, part by part and step by step
        let (_, sqrt) = lockstep_time(Kernel::Sqrt, Some(&team), shape(50));
        let whole: f64 = (0..50_000u64).map(|i| (i as f64).sqrt()).sum();
        assert!(
            (sqrt - whole).abs() < 1e-9 * whole,
            "{sqrt} against {whole}"
        );
        // one step less is less work
        let (_, fewer) = lockstep_time(Kernel::Sqrt, Some(&team), shape(49));
        assert!(fewer < sqrt);
    }

    #[test]
    fn the_fma_chains_do_the_arithmetic_they_claim() {
        // x <- x m + c from x0 = seed, `rounds` times, in 32 lanes
        let (m, c) = (0.999_999f64, 1e-6);
        let rounds = 1000;
        let mut x = 2.0f64;
        for _ in 0..rounds {
            x = x.mul_add(m, c);
        }
        let got = fma_chains(rounds, 2.0);
        assert!(
            (got - 32.0 * x).abs() <= 1e-12 * got,
            "{got} against {}",
            32.0 * x
        );
        assert!(Kernel::Fma.units_for(1e-3).unwrap() > 0);
    }
}
