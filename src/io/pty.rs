//! Pseudo-terminals as fake serial ports: a master that navfuse writes sensor bytes into, and a slave
//! device that `navfuse run` opens like a real port, reached through a stable symlink (as udev's
//! /dev/serial/by-id links) so that a "re-plugged" port — a new pseudo-terminal — is found again.

use std::io::Write;
use std::path::{Path, PathBuf};

pub struct FakePort {
    /// The stable path the node is configured with (a symlink to the slave device).
    pub link: PathBuf,
    master: serialport::TTYPort,
    // Held open so the slave keeps its raw settings while the node is not attached.
    _slave: serialport::TTYPort,
}

impl FakePort {
    /// A new pseudo-terminal, linked at `link` (replacing an old link).
    pub fn create(link: &Path) -> std::io::Result<FakePort> {
        let (mut master, slave) = serialport::TTYPort::pair().map_err(std::io::Error::other)?;
        // A reader that stalls (or is gone) blocks the writer for at most this long.
        serialport::SerialPort::set_timeout(&mut master, std::time::Duration::from_secs(5))
            .map_err(std::io::Error::other)?;
        // Not inherited by processes started later (a node started after its fake ports must see
        // them close when they are "unplugged").
        for fd in [
            std::os::fd::AsRawFd::as_raw_fd(&master),
            std::os::fd::AsRawFd::as_raw_fd(&slave),
        ] {
            nix::fcntl::fcntl(
                fd,
                nix::fcntl::FcntlArg::F_SETFD(nix::fcntl::FdFlag::FD_CLOEXEC),
            )
            .map_err(std::io::Error::other)?;
        }
        let name = serialport::SerialPort::name(&slave)
            .ok_or_else(|| std::io::Error::other("pseudo-terminal without a name"))?;
        let tmp = link.with_extension("tmp-link");
        let _ = std::fs::remove_file(&tmp);
        std::os::unix::fs::symlink(&name, &tmp)?;
        std::fs::rename(&tmp, link)?;
        Ok(FakePort {
            link: link.to_path_buf(),
            master,
            _slave: slave,
        })
    }

    /// Writes all bytes into the port (the node reads them from the slave).
    pub fn write_all(&mut self, b: &[u8]) -> std::io::Result<()> {
        self.master.write_all(b)?;
        self.master.flush()
    }

    /// "Unplugs" the port: closes both ends and removes the link.
    pub fn unplug(self) {
        let _ = std::fs::remove_file(&self.link);
    }
}
