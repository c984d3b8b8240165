//! The `CellState` message of a lab: what monitoring, recording and the bridge see of the cell
//! at every control period.

use anyhow::Result;
use dem_msgs::{CellState, Header};
use dem_sim::diagnostics::{self, EquilibriumReport};
use dem_sim::programme::Lab;

/// Diagnostics that need a pass over the contact network (rattlers, unbalanced forces); they
/// are refreshed every few periods and carried over in between.
#[derive(Debug, Clone, Copy, Default)]
pub struct NetworkDiagnostics {
    /// Largest net force on a non-rattler / (P d).
    pub max_unbalanced_force: f64,
    /// Largest net torque on a non-rattler / (P d^2).
    pub max_unbalanced_torque: f64,
    /// Elastic energy of the contacts.
    pub elastic_energy: f64,
    /// Coordination over all disks.
    pub coordination: f64,
    /// Coordination of the non-rattlers.
    pub coordination_non_rattlers: f64,
    /// Force-carrying contacts.
    pub contacts: u32,
}

impl NetworkDiagnostics {
    /// Measures the lab's current state.
    pub fn measure(lab: &mut Lab) -> Result<Self> {
        let eq: EquilibriumReport = lab.equilibrium()?;
        let c = diagnostics::coordination(&lab.sim);
        Ok(NetworkDiagnostics {
            max_unbalanced_force: eq.force,
            max_unbalanced_torque: eq.torque,
            elastic_energy: diagnostics::elastic_energy(&lab.sim),
            coordination: c.z,
            coordination_non_rattlers: c.z_star,
            contacts: c.contacts as u32,
        })
    }
}

/// The cell state of `lab` with the given stress (the one measured at the boundary) and
/// network diagnostics.
pub fn cell_state(lab: &Lab, stress: [f64; 3], net: &NetworkDiagnostics) -> Result<CellState> {
    let cell = &lab.sim.cell;
    let (h, l) = (cell.h, cell.l);
    let msg = CellState {
        header: Header::now(lab.sim.step, lab.sim.time),
        cell_matrix: [h[(0, 0)], h[(0, 1)], h[(1, 0)], h[(1, 1)]],
        stress,
        strain: cell.strain(),
        log_strain: cell.log_strain,
        velocity_gradient: [l[(0, 0)], l[(0, 1)], l[(1, 0)], l[(1, 1)]],
        max_unbalanced_force: net.max_unbalanced_force,
        max_unbalanced_torque: net.max_unbalanced_torque,
        kinetic_energy: diagnostics::kinetic_energy(&lab.sim.particles, None),
        elastic_energy: net.elastic_energy,
        coordination: net.coordination,
        coordination_non_rattlers: net.coordination_non_rattlers,
        solid_fraction: diagnostics::solid_fraction(&lab.sim),
        particles: lab.sim.particles.len() as u32,
        contacts: net.contacts,
    };
    msg.validate()?;
    Ok(msg)
}
