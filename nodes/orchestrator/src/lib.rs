//! `dem-orchestrator`: runs a stress-probe campaign (DESIGN §3) described in one TOML file over a
//! pool of `dem-sim` workers, each in lock step with its own `dem-servo`, through the job
//! protocol of `dem_bus::jobs`. A journal on disk makes the campaign resumable; the job of a
//! worker that dies is re-queued.

pub mod campaign;
pub mod journal;
pub mod outputs;
pub mod publish;
pub mod run;
pub mod worker;
