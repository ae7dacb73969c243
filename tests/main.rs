mod cli;
mod engine;
mod measure;
mod plugins;
mod render;
mod sweep;
