//! `dem-bus`: the transport of the DEM node system over iceoryx2 shared memory.
//!
//! * [`ports`]: every service of a run, namespaced `/dem/<run>/<topic>`, with the quality of
//!   service both ends must agree on;
//! * [`lockstep`]: the simulator and the servo in lock step — one [`dem_msgs::ServoInput`] per
//!   control boundary, answered by exactly one [`dem_msgs::ServoCommand`]; the simulator takes no
//!   step without it, pauses when the servo is gone and resumes when one attaches, with the
//!   servo law's state handed over;
//! * [`compose`]: the servo law in the simulator's process (composition mode), answering
//!   exactly as a servo process does;
//! * [`setpoint`]: set-point changes of a running stage at a named boundary;
//! * [`convert`]: the exact, lossless mapping between the engine's types and the messages.
//!
//! The engine (`dem-sim`) and the laws (`dem-servo`) know nothing of this crate.

pub mod compose;
pub mod convert;
pub mod jobs;
pub mod lockstep;
/// The services and their quality of service (`dem_ports`, shared with the nodes that do not
/// need the engine: recorder, analysis).
pub use dem_ports as ports;
/// Ending a node with its parent process (`dem_ports::parent`).
pub use dem_ports::parent;
pub mod setpoint;
pub mod snapshot;
pub mod state;

pub use lockstep::{LockstepConfig, ServoEnd, SimEnd};
