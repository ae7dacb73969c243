//! Scenario plugins. The engine in `src/` never depends on this module; the
//! command line registers these plugins in [`registry`].

pub mod droplet;

use crate::scenario::PluginRegistry;

/// Every plugin that ships with `colony`, under the name a scenario file uses.
pub fn registry() -> PluginRegistry {
    let mut r = PluginRegistry::default();
    r.register::<droplet::Droplet>(
        "droplet",
        "well-mixed droplet: cells of several populations at random in a disk, pre-grown to half their division length",
    );
    r
}
