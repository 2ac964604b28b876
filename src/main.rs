//! `uav-marl`: the command line (the commands are in `src/cli/`, one file each).

mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    // End quietly when the reader of stdout goes away (`uav-marl inspect F | head`), as other
    // command-line tools do, instead of panicking on the broken pipe.
    #[cfg(unix)]
    // SAFETY: sets the default action of one signal, before any other thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    uav_marl::memory::keep_freed_memory();
    // SAFETY: no other thread exists yet.
    unsafe { uav_marl::backend::pin_default_device_to_cpu() };
    match cli::run(cli::Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => match e.chain().find_map(|c| c.downcast_ref::<uav_marl::signals::Interrupted>()) {
            Some(stopped) => {
                eprintln!("{stopped}");
                ExitCode::from(uav_marl::signals::STOPPED_EXIT as u8)
            }
            None => {
                eprintln!("error: {e:#}");
                ExitCode::FAILURE
            }
        },
    }
}
