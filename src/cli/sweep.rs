//! `uav-marl sweep`: a sweep file's grid x seeds (or one shard of it), and `sweep merge`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;

use uav_marl::backend::BackendKind;
use uav_marl::env::Engine;

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SweepArgs {
    #[command(subcommand)]
    action: Option<SweepAction>,
    /// The sweep file (TOML: `base`, `seeds`, `episodes`, `eval_episodes`, `[grid]`).
    file: Option<PathBuf>,
    /// Output folder (default: runs/sweep-<file name>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Run only the I-th (from 0) of N disjoint shares of the sweep's units (one grid point's
    /// chunk of `batch_seeds` seeds each), e.g. `--shard 2/8`.
    #[arg(long)]
    shard: Option<uav_marl::sweep::Shard>,
    /// List the runs and where each stands; run nothing.
    #[arg(long)]
    dry_run: bool,
    /// Write an sbatch job-array script (one array task per shard) to this file; run nothing.
    #[arg(long)]
    slurm_script: Option<PathBuf>,
    /// Array tasks of the Slurm script.
    #[arg(long, default_value_t = 4)]
    slurm_shards: usize,
    /// CPUs per array task.
    #[arg(long, default_value_t = 2)]
    slurm_cpus: usize,
    /// Memory per array task.
    #[arg(long, default_value = "8G")]
    slurm_mem: String,
    /// Time limit per array task.
    #[arg(long, default_value = "12:00:00")]
    slurm_time: String,
    /// Slurm partition.
    #[arg(long)]
    slurm_partition: Option<String>,
    /// GPUs per array task (adds `--gres=gpu:N`).
    #[arg(long, default_value_t = 0)]
    slurm_gpus: usize,
    /// Backend to run on (default: flex where built in, else ndarray).
    #[arg(long, value_enum, default_value_t = BackendKind::default_cpu())]
    backend: BackendKind,
    /// Environment engine (default: the fused kernel on CPU backends, the fused CubeCL kernel (cube) on wgpu).
    #[arg(long, value_enum)]
    engine: Option<Engine>,
}

#[derive(Debug, Subcommand)]
pub enum SweepAction {
    /// One table over the finished runs of a sweep folder (`results.md`, `results.csv`,
    /// `results.json` in the marl-eval layout, `curves/<point>.png`).
    Merge {
        /// The sweep's output folder.
        dir: PathBuf,
    },
}

pub fn sweep(args: SweepArgs) -> Result<()> {
    use uav_marl::sweep::{Manifest, SlurmResources, merge, run_sweep, slurm_script};
    if let Some(SweepAction::Merge { dir }) = &args.action {
        let (table, incomplete) = merge(dir)?;
        print!("{}", std::fs::read_to_string(dir.join("results.md"))?);
        eprintln!("{} grid points merged, {} runs incomplete", table.len(), incomplete.len());
        return Ok(());
    }
    let file = args.file.as_ref().context("give a sweep file (or `sweep merge DIR`)")?;
    let manifest = Manifest::from_file(file)?;
    let stem = file.file_stem().map_or("sweep".into(), |s| s.to_string_lossy().into_owned());
    let out = args.out.clone().unwrap_or_else(|| PathBuf::from(format!("runs/sweep-{stem}")));
    if let Some(script) = &args.slurm_script {
        anyhow::ensure!(args.slurm_shards >= 1, "--slurm-shards must be at least 1");
        let abs = |p: &std::path::Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
        let exe = std::env::current_exe().context("cannot find this program's path")?;
        let resources = SlurmResources {
            shards: args.slurm_shards,
            cpus: args.slurm_cpus,
            mem: args.slurm_mem.clone(),
            time: args.slurm_time.clone(),
            partition: args.slurm_partition.clone(),
            gpus: args.slurm_gpus,
        };
        manifest.save_or_check(&out)?;
        let text = slurm_script(&exe, &abs(file), &abs(&out), args.backend.name(), &resources);
        std::fs::write(script, text).with_context(|| format!("cannot write {}", script.display()))?;
        println!(
            "wrote {}: {} array tasks over {} runs",
            script.display(),
            args.slurm_shards,
            manifest.runs(&out)?.len()
        );
        println!("submit:  sbatch {}", script.display());
        println!("merge:   {} sweep merge {}   (when every array task has ended)", exe.display(), out.display());
        return Ok(());
    }
    if args.dry_run {
        for r in manifest.runs(&out)? {
            let mine = Manifest::in_shard(&r, args.shard);
            if mine {
                println!(
                    "{:>4}  {:<50} seed {:<4} {:?}  {}",
                    r.index,
                    r.point.name,
                    r.seed,
                    manifest.status(&r),
                    r.dir.display()
                );
            }
        }
        return Ok(());
    }
    let device = args.backend.device()?;
    let engine = args.engine.unwrap_or(args.backend.default_engine());
    run_sweep(&manifest, &out, args.shard, engine, &device, true)
}
