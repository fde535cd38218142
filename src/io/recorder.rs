//! The raw recorder: every input of the fuser, in its order, to framed files (format:
//! [`crate::fuse::record`]), rotated by size, flushed and synced once a second so that a power cut
//! loses at most the last second.

use crate::fuse::record::{Record, RecordingHeader, encode_header, encode_record};
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

pub struct Recorder {
    dir: PathBuf,
    stem: String,
    header: RecordingHeader,
    rotate_bytes: u64,
    file: std::io::BufWriter<File>,
    written: u64,
    buf: Vec<u8>,
    pub files: Vec<PathBuf>,
}

impl Recorder {
    /// Starts `<dir>/<stem>-000.nfrec`.
    pub fn create(
        dir: &Path,
        stem: &str,
        header: RecordingHeader,
        rotate_bytes: u64,
    ) -> std::io::Result<Self> {
        // Owner-only: a recording is the aircraft's trajectory and its configuration.
        std::os::unix::fs::DirBuilderExt::mode(std::fs::DirBuilder::new().recursive(true), 0o700)
            .create(dir)?;
        let (file, path) = Self::open_part(dir, stem, &header, 0)?;
        Ok(Recorder {
            dir: dir.to_path_buf(),
            stem: stem.into(),
            header,
            rotate_bytes: rotate_bytes.max(1 << 16),
            written: 0,
            file,
            buf: Vec::with_capacity(8192),
            files: vec![path],
        })
    }

    fn open_part(
        dir: &Path,
        stem: &str,
        header: &RecordingHeader,
        part: u32,
    ) -> std::io::Result<(std::io::BufWriter<File>, PathBuf)> {
        let path = dir.join(format!("{stem}-{part:03}.nfrec"));
        let f = std::os::unix::fs::OpenOptionsExt::mode(
            std::fs::OpenOptions::new().create_new(true).write(true),
            0o600,
        )
        .open(&path)?;
        let mut w = std::io::BufWriter::with_capacity(1 << 16, f);
        let mut h = header.clone();
        h.part = part;
        w.write_all(&encode_header(&h))?;
        Ok((w, path))
    }

    pub fn write(&mut self, r: &Record) -> std::io::Result<()> {
        self.buf.clear();
        encode_record(r, &mut self.buf);
        self.file.write_all(&self.buf)?;
        self.written += self.buf.len() as u64;
        if self.written >= self.rotate_bytes {
            self.rotate()?;
        }
        Ok(())
    }

    /// Closes the current part (synced) and starts the next (size limit, or SIGHUP).
    pub fn rotate(&mut self) -> std::io::Result<()> {
        self.sync()?;
        let part = self.files.len() as u32;
        let (f, p) = Self::open_part(&self.dir, &self.stem, &self.header, part)?;
        self.file = f;
        self.files.push(p);
        self.written = 0;
        Ok(())
    }

    /// Flush to the kernel and to the disk.
    pub fn sync(&mut self) -> std::io::Result<()> {
        self.file.flush()?;
        self.file.get_ref().sync_data()
    }
}
