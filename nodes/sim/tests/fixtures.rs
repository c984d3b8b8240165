//! The committed fixture is what its recipe produces: preparing the small A4 scene (400 disks,
//! seed 1, 2 force blocks) again gives a bit-identical lab. `DEM_WRITE_FIXTURES=1` rewrites it
//! instead.

mod common;

use common::*;
use dem_sim::checkpoint;
use dem_sim::programme::{Family, LAB_CHECKPOINT, PreparationSpec, prepare};

#[test]
fn a4_fixture_is_reproducible_from_its_recipe() {
    let spec = PreparationSpec {
        force_blocks: 2,
        ..PreparationSpec::family(Family::A4, 400, 1)
    };
    let (lab, _) = prepare(&spec, |_, _| {}).unwrap();
    let path = fixture("a4_400.lab.json");
    if std::env::var_os("DEM_WRITE_FIXTURES").is_some() {
        checkpoint::save(&path, &lab, LAB_CHECKPOINT).unwrap();
        return;
    }
    let committed = a4_lab();
    assert_eq!(
        committed.sim.step, lab.sim.step,
        "the recipe takes a different number of steps"
    );
    assert_eq!(checkpoint::digest(&committed), checkpoint::digest(&lab));
}
