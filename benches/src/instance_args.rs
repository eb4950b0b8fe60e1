//! The command-line arguments that attach a benchmark tool to a running instance: its name and
//! iceoryx2's root path and prefix. Shared by the tools that act on an instance from outside
//! (`rtdrive-bench-flood`, `rtdrive-bench-command`), so each validates them the same way.

use rtdrive_ipc::IpcConfig;

/// `--instance NAME [--root-path P] [--prefix X]`.
#[derive(Debug, Clone, clap::Args)]
pub struct InstanceArgs {
    /// The instance.
    #[arg(long)]
    pub instance: String,
    /// iceoryx2's root path of the instance (`[ipc] root_path`); default the product's.
    #[arg(long)]
    pub root_path: Option<String>,
    /// iceoryx2's file prefix of the instance (`[ipc] prefix`); default the product's.
    #[arg(long)]
    pub prefix: Option<String>,
}

impl InstanceArgs {
    /// The instance's iceoryx2 configuration, validated (an error names what is wrong).
    pub fn ipc(&self) -> Result<IpcConfig, String> {
        let mut ipc = IpcConfig::for_instance(&self.instance);
        if let Some(r) = &self.root_path {
            ipc.root_path = r.clone();
        }
        if let Some(p) = &self.prefix {
            ipc.prefix = p.clone();
        }
        ipc.validate().map_err(|e| e.to_string())?;
        Ok(ipc)
    }
}
