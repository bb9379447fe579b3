//! `ridesweep merge DIR... --out OUT`: the options of joining shard
//! directories, and what it prints. The checks and the join are the
//! library's `sweep::merge::merge_shards`; the summary is printed as a single
//! run prints it.
use std::path::PathBuf;

use clap::Args;

use ridesweep::sweep::merge::{merge_shards, MergeRequest};

use super::sweep::{print_assembled, verify_count};
use super::CliResult;

#[derive(Args, Debug)]
pub struct MergeArgs {
    /// The shard output directories, in any order (every K of 1..N once).
    #[arg(required = true, value_name = "DIR")]
    pub dirs: Vec<PathBuf>,
    /// Output directory for the joined run.
    #[arg(long)]
    pub out: PathBuf,
    /// Directory for the maps (default: the output directory).
    #[arg(long, conflicts_with = "no_maps")]
    pub figures: Option<PathBuf>,
    /// Recompute N random points (at most 1000) on the CPU and report the worst differences.
    #[arg(long, default_value_t = 0, value_parser = verify_count)]
    pub verify: usize,
    /// Do not draw maps.
    #[arg(long)]
    pub no_maps: bool,
    /// Print summary.json on stdout instead of a human summary.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: MergeArgs) -> CliResult {
    let (plan, assembled) = merge_shards(&MergeRequest {
        dirs: args.dirs,
        out: args.out,
        figures: args.figures,
        verify: args.verify,
        no_maps: args.no_maps,
    })?;
    print_assembled(&plan, &assembled, args.json, None);
    assembled.verdict()
}
