mod cli;
mod engine;
mod plugins;
mod sweep;
