#![doc = include_str!("README.md")]

pub mod annulus;
pub mod droplet;
pub mod founder;
pub mod from_file;
pub mod ring;

use crate::scenario::PluginRegistry;

/// Every plugin that ships with `colony`, under the name a scenario file uses.
pub fn registry() -> PluginRegistry {
    let mut r = PluginRegistry::default();
    r.register::<droplet::Droplet>(
        "droplet",
        "well-mixed droplet: cells of several populations at random in a disk, pre-grown to half their division length",
    )
    .register::<ring::TracerRing>(
        "tracer_ring",
        "a ring of passive tracer rods, tangential and end to end, around the cells placed before it",
    )
    .register::<ring::Ring>(
        "ring",
        "a ring of tangential rods of any population (growing: at half their division length) around the cells placed before it",
    )
    .register::<annulus::Annulus>(
        "annulus",
        "a droplet of one population inside a tangential ring of another (paper Fig. 6C-D)",
    )
    .register::<from_file::CellsFromFile>(
        "cells_from_file",
        "cells read from a snapshot CSV (a restart, or an initial condition from another tool)",
    )
    .register::<founder::SingleFounder>("single_founder", "one founder cell");
    r
}
