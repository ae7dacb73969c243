mod cli;
mod engine;
mod plugins;
