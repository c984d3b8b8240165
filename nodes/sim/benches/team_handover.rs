//! The cost of one hand-over of a [`Team`]: [`Team::for_each_part`] over parts that do almost
//! nothing, so that what is timed is the leader publishing the job, the members joining,
//! claiming parts and leaving, and the leader seeing the last one go. A time step of the
//! engine makes two such hand-overs (the force pass and the per-disk pass), so twice this
//! figure is the least a 2-thread step can cost above half the 1-thread step.
//!
//! * `team_handover/<size>x<parts>`: a team of `size` threads (pinned where the system allows
//!   it), `parts` parts each adding one number.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use dem_sim::team::Team;

fn handover(c: &mut Criterion) {
    let mut group = c.benchmark_group("team_handover");
    for (size, parts) in [(1, 16), (2, 16), (2, 22)] {
        let team = match Team::pinned(size) {
            Ok(t) => t,
            Err(e) => {
                eprintln!("team_handover: no pinned team of {size} ({e}); an unbound one");
                match Team::new(size) {
                    Ok(t) => t,
                    Err(e) => {
                        eprintln!("team_handover: no team of {size}: {e}; skipping");
                        continue;
                    }
                }
            }
        };
        let mut work: Vec<u64> = vec![0; parts];
        group.bench_function(format!("{size}x{parts}"), |b| {
            b.iter(|| {
                team.for_each_part(&mut work, |k, w| *w = black_box(*w + k as u64));
            })
        });
        black_box(&work);
    }
    group.finish();
}

criterion_group!(benches, handover);
criterion_main!(benches);
