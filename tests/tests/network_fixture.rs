//! The committed contact network of dem-analysis's floppy-mode tests
//! (`nodes/analysis/tests/fixtures/b4_64_network.json`) is what its recipe produces: the
//! 64-disk B4 specimen of seed 1 (frictional preparation, kappa = 1e4), prepared by
//! `PreparationSpec::family(Family::B4, 64, 1)` with 2 force blocks (named, since the count is
//! part of the arithmetic: a preparation from a gas amplifies the last bits of another
//! summation order into another specimen, and the floppy-mode and rigidity tests are written
//! for this one), and written by `dem_bus::snapshot`.
//! `DEM_WRITE_FIXTURES=1` rewrites it instead.

use std::path::PathBuf;

use dem_sim::programme::{Family, PreparationSpec, prepare};

#[test]
fn b4_network_fixture_is_reproducible_from_its_recipe() {
    let spec = PreparationSpec {
        force_blocks: 2,
        ..PreparationSpec::family(Family::B4, 64, 1)
    };
    let (lab, _) = prepare(&spec, |_, _| {}).expect("the B4 recipe prepares");
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../nodes/analysis/tests/fixtures/b4_64_network.json");
    if std::env::var_os("DEM_WRITE_FIXTURES").is_some() {
        dem_bus::snapshot::write_network(&path, &lab.sim).expect("fixture written");
        return;
    }
    let committed = std::fs::read_to_string(&path).expect("the fixture is committed");
    let fresh = serde_json::to_string(&dem_bus::snapshot::network_snapshot(&lab.sim))
        .expect("a network serialises");
    assert!(
        committed == fresh,
        "the recipe gives a different network than the committed fixture (rewrite it with DEM_WRITE_FIXTURES=1 if the engine changed on purpose)"
    );
}
