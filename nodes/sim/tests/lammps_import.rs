//! Import of LAMMPS `write_data` files: a file written by hand in LAMMPS' layout, and its
//! malformed variants, each refused with the line at fault.

use std::path::Path;

use dem_sim::lammps::{MassConvention, parse};

const GOOD: &str = "LAMMPS data file via write_data, version 29 Sep 2021, timestep = 10

3 atoms
1 atom types

0 10 xlo xhi
-1 9 ylo yhi
-0.5 0.5 zlo zhi
2 0 0 xy xz yz

Atoms # sphere

3 1 1.2 1.25 7.5 4.0 0 0 0 0
1 1 1.0 1.5 1.0 1.0 0 1 0 0
2 1 0.8 1.875 12.0 -0.5 0 -1 1 0

Velocities

1 0.1 -0.2 0 0 0 0.5
2 0 0 0 0 0 0
3 0 0.3 0 0 0 -1
";

#[test]
fn reads_a_sheared_box_sorted_by_id_with_lammps_masses() {
    let pk = parse(GOOD, Path::new("good.data"), MassConvention::LammpsFile).unwrap();
    assert_eq!(pk.ids, vec![1, 2, 3]);
    assert_eq!(pk.cell.h, dem_sim::Mat2::new(10.0, 2.0, 0.0, 10.0));
    let p = &pk.particles;
    // density * 4/3 pi r^3 = pi r^2 for density = 3/(4 r)
    for k in 0..3 {
        let r = p.radius[k];
        assert!(
            (p.mass[k] - std::f64::consts::PI * r * r).abs() < 1e-12,
            "mass {k}"
        );
        assert!((p.inertia[k] - 0.5 * p.mass[k] * r * r).abs() < 1e-15);
        assert!((0.0..1.0).contains(&p.s[k].x) && (0.0..1.0).contains(&p.s[k].y));
    }
    // atom 1 at (1, 1), lo = (0, -1): s = H^-1 (r - lo) = ((1 - 2*0.2)/10, 0.2)
    assert!((p.s[0] - dem_sim::Vec2::new(0.06, 0.2)).norm() < 1e-12);
    // atom 2 at (12, -0.5) is outside the box: wrapped
    let r2 = pk.cell.h * p.s[1] + pk.origin;
    let d = r2 - dem_sim::Vec2::new(12.0, -0.5);
    let s = pk.cell.h.try_inverse().unwrap() * d;
    assert!((s.x - s.x.round()).abs() < 1e-12 && (s.y - s.y.round()).abs() < 1e-12);
    assert_eq!((p.v[0].x, p.v[0].y, p.omega[0]), (0.1, -0.2, 0.5));
    assert_eq!(p.omega[2], -1.0);
    let areal = parse(GOOD, Path::new("good.data"), MassConvention::Areal(2.0)).unwrap();
    assert!((areal.particles.mass[1] - 2.0 * std::f64::consts::PI * 0.16).abs() < 1e-12);
}

fn refused(text: &str) -> String {
    parse(text, Path::new("bad.data"), MassConvention::LammpsFile)
        .expect_err("must be refused")
        .to_string()
}

#[test]
fn malformed_files_name_the_line() {
    let m = refused(&GOOD.replace("1 1 1.0 1.5 1.0 1.0 0 1 0 0", "1 1 1.0 1.5 abc 1.0 0 1 0 0"));
    assert!(m.starts_with("bad.data:14:") && m.contains("`abc`"), "{m}");
    let m = refused(&GOOD.replace("1 1 1.0 1.5 1.0 1.0 0 1 0 0", "1 1 1.0 1.5 1.0"));
    assert!(
        m.starts_with("bad.data:14:") && m.contains("7 or 10 fields"),
        "{m}"
    );
    let m = refused(&GOOD.replace("1 1 1.0 1.5", "1 1 -1.0 1.5"));
    assert!(m.contains(":14:") && m.contains("diameter"), "{m}");
    let m = refused(&GOOD.replace("1 1 1.0 1.5 1.0 1.0", "1 1 1.0 1.5 nan 1.0"));
    assert!(m.contains(":14:") && m.contains("not finite"), "{m}");
    let m = refused(&GOOD.replace("3 atoms", "4 atoms"));
    assert!(m.contains("declares 4 atoms"), "{m}");
    let m = refused(&GOOD.replace("0 10 xlo xhi\n", ""));
    assert!(m.contains("xlo xhi"), "{m}");
    let m = refused(&GOOD.replace("Atoms # sphere", "Atoms # atomic"));
    assert!(m.contains("only `sphere`"), "{m}");
    let m = refused(&GOOD.replace("2 0 0 0 0 0 0", "7 0 0 0 0 0 0"));
    assert!(m.contains(":20:") && m.contains("unknown atom id 7"), "{m}");
    let m = refused(&GOOD.replace("2 0 0 xy xz yz", "2 1 0 xy xz yz"));
    assert!(m.contains("xz and yz"), "{m}");
}

#[test]
fn the_shared_bench_packing_loads_when_present() {
    // optional: the dense LAMMPS packing of the benchmarks (not shipped with the product)
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/bench/dense1400.data");
    if !path.exists() {
        eprintln!("skipped: {} not present", path.display());
        return;
    }
    let pk = dem_sim::lammps::read(&path, MassConvention::LammpsFile).unwrap();
    assert_eq!(pk.particles.len(), 1400);
    let law = dem_sim::ContactLaw {
        kn: 1e4,
        kt: 1e4,
        mu: 0.3,
        zeta: 0.9,
        typical_mass: std::f64::consts::PI / 4.0,
        damping: Default::default(),
    };
    let mut s = dem_sim::SimState::new(pk.particles, pk.cell, law, 5e-4, 0.1).unwrap();
    dem_sim::Engine::new().ensure_ready(&mut s).unwrap();
    let z = 2.0 * s.neighbors.contacts() as f64 / 1400.0;
    assert!((2.5..3.1).contains(&z), "z = {z} (LAMMPS reported ~2.76)");
}

/// Renumbered in space order, every disk keeps its atom id: here the three atoms lie along
/// the first strip in the order 2, 3, 1.
#[test]
fn space_order_renumbers_the_disks_with_their_ids() {
    let text = GOOD
        .replace("1 1 1.0 1.5 1.0 1.0 0 1 0 0", "1 1 1.0 1.5 9.0 1.0 0 1 0 0")
        .replace(
            "3 1 1.2 1.25 7.5 4.0 0 0 0 0",
            "3 1 1.2 1.25 7.5 -0.8 0 0 0 0",
        );
    let pk = parse(&text, Path::new("x.data"), MassConvention::LammpsFile).unwrap();
    let ordered = pk.clone().in_space_order().unwrap();
    assert_eq!(ordered.ids, vec![2, 3, 1]);
    assert_eq!((ordered.cell.h, ordered.origin), (pk.cell.h, pk.origin));
    for (k, id) in ordered.ids.iter().enumerate() {
        let was = pk.ids.iter().position(|i| i == id).unwrap();
        let (a, b) = (&ordered.particles, &pk.particles);
        assert_eq!(
            (a.s[k], a.radius[k], a.mass[k], a.v[k], a.omega[k]),
            (b.s[was], b.radius[was], b.mass[was], b.v[was], b.omega[was]),
            "atom {id}"
        );
    }
}
