#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

pub mod accuracy;
pub mod bench;
pub mod chart;
pub mod collect;
pub mod components;
pub mod contact_batch;
pub mod correlation;
pub mod draw;
pub mod engine;
pub mod geometry;
pub mod growth;
pub mod implicit;
pub mod integrate;
pub mod lineage;
pub mod measure;
pub mod mechanics;
pub mod neighbour_list;
pub mod neighbours;
pub mod nematic;
pub mod order;
pub mod output;
pub mod parallel;
pub mod params;
pub mod periphery;
pub mod placement;
pub mod plot;
pub mod progress;
pub mod render;
pub mod run;
pub mod scenario;
pub mod snapshot;
pub mod stability;
pub mod sweep;
pub mod trig;

/// Scenario plugins. They live in the top-level `plugins/` folder so that the
/// engine (everything else in this crate) visibly does not depend on them:
/// nothing under `src/` except the command line uses `crate::plugins`.
#[path = "../plugins/mod.rs"]
pub mod plugins;
