//! `navfuse post`'s scratch files: what one pass produced, kept on disk for the next instead of
//! being computed again or held in memory. The first pass leaves the parsed IMU log (the later
//! passes read it instead of parsing the CSV again: parsing a row costs about half as much as
//! filtering it), and each smoothing pass leaves its forward solutions (the output pass smooths
//! them instead of running the filter again). On disk so that memory does not grow with the flight:
//! about 60 bytes per IMU record and 400 per solution, 0.3 GB per hour at 200 Hz, in the output
//! directory, removed when the [`Spill`] is dropped.
//!
//! Layout: per item, its postcard encoding's length (u32, little-endian), then the encoding.

use serde::Serialize;
use serde::de::DeserializeOwned;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::marker::PhantomData;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// A scratch file of `T`s: written once, read any number of times, removed on drop.
pub struct Spill<T> {
    path: PathBuf,
    /// The first write error, set by the writing side (a full disk must not pass for the end).
    error: Arc<Mutex<Option<std::io::Error>>>,
    _t: PhantomData<fn() -> T>,
}

/// Writes items into a spill file.
pub struct SpillWriter<T> {
    w: Option<BufWriter<File>>,
    buf: Vec<u8>,
    error: Arc<Mutex<Option<std::io::Error>>>,
    _t: PhantomData<fn(&T)>,
}

impl<T: Serialize + DeserializeOwned> Spill<T> {
    /// Creates the file at `path` (replacing any) with its writer.
    pub fn create(path: &Path) -> std::io::Result<(Spill<T>, SpillWriter<T>)> {
        let f = File::create(path)?;
        let error = Arc::new(Mutex::new(None));
        Ok((
            Spill {
                path: path.to_path_buf(),
                error: error.clone(),
                _t: PhantomData,
            },
            SpillWriter {
                w: Some(BufWriter::with_capacity(1 << 16, f)),
                buf: Vec::with_capacity(512),
                error,
                _t: PhantomData,
            },
        ))
    }

    /// The first error writing the file, if any.
    pub fn write_error(&self) -> Option<String> {
        self.error
            .lock()
            .ok()
            .as_deref()
            .and_then(Option::as_ref)
            .map(|e| e.to_string())
    }

    /// The items again, in the order written (the writer must have been finished or dropped).
    /// Fails if writing them failed.
    pub fn read(&self) -> std::io::Result<SpillReader<T>> {
        if let Some(e) = self.error.lock().ok().as_deref().and_then(Option::as_ref) {
            return Err(std::io::Error::new(e.kind(), e.to_string()));
        }
        Ok(SpillReader {
            r: BufReader::with_capacity(1 << 16, File::open(&self.path)?),
            buf: Vec::with_capacity(512),
            failed: false,
            _t: PhantomData,
        })
    }
}

impl<T> Drop for Spill<T> {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

impl<T: Serialize> SpillWriter<T> {
    /// Appends one item; after the first error nothing more is written and [`Spill::read`] returns
    /// that error.
    pub fn push(&mut self, item: &T) {
        let Some(w) = self.w.as_mut() else { return };
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        let res = postcard::to_extend(item, buf)
            .map_err(std::io::Error::other)
            .and_then(|buf| {
                let len = u32::try_from(buf.len()).map_err(std::io::Error::other)?;
                w.write_all(&len.to_le_bytes())?;
                w.write_all(&buf)?;
                Ok(buf)
            });
        match res {
            Ok(buf) => self.buf = buf,
            Err(e) => self.fail(e),
        }
    }

    /// Flushes the file; [`Spill::read`] returns any error.
    pub fn finish(&mut self) {
        if let Some(mut w) = self.w.take() {
            if let Err(e) = w.flush() {
                self.fail(e);
            }
        }
    }

    fn fail(&mut self, e: std::io::Error) {
        self.w = None;
        if let Ok(mut slot) = self.error.lock() {
            slot.get_or_insert(e);
        }
    }
}

impl<T> Drop for SpillWriter<T> {
    fn drop(&mut self) {
        if let Some(mut w) = self.w.take() {
            if let Err(e) = w.flush() {
                if let Ok(mut slot) = self.error.lock() {
                    slot.get_or_insert(e);
                }
            }
        }
    }
}

/// Passes an iterator's items through and writes each into a spill file (finished when the
/// iterator ends), so that a pass on another thread can leave its input for the next pass.
pub struct Tee<I: Iterator> {
    inner: I,
    w: SpillWriter<I::Item>,
}

impl<I: Iterator> Tee<I>
where
    I::Item: Serialize,
{
    pub fn new(inner: I, w: SpillWriter<I::Item>) -> Self {
        Tee { inner, w }
    }
}

impl<I: Iterator> Iterator for Tee<I>
where
    I::Item: Serialize,
{
    type Item = I::Item;
    fn next(&mut self) -> Option<I::Item> {
        let item = self.inner.next();
        match &item {
            Some(x) => self.w.push(x),
            None => self.w.finish(),
        }
        item
    }
}

/// Reads a spill file's items back; a read or decoding error (the file changed under us) is the
/// last item.
pub struct SpillReader<T> {
    r: BufReader<File>,
    buf: Vec<u8>,
    failed: bool,
    _t: PhantomData<fn() -> T>,
}

impl<T: DeserializeOwned> SpillReader<T> {
    fn item(&mut self) -> std::io::Result<Option<T>> {
        let mut len = [0u8; 4];
        let mut got = 0;
        while got < 4 {
            match self.r.read(&mut len[got..])? {
                0 if got == 0 => return Ok(None),
                0 => return Err(std::io::ErrorKind::UnexpectedEof.into()),
                n => got += n,
            }
        }
        self.buf.resize(u32::from_le_bytes(len) as usize, 0);
        self.r.read_exact(&mut self.buf)?;
        postcard::from_bytes(&self.buf)
            .map(Some)
            .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))
    }
}

impl<T: DeserializeOwned> Iterator for SpillReader<T> {
    type Item = std::io::Result<T>;
    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        match self.item() {
            Ok(x) => x.map(Ok),
            Err(e) => {
                self.failed = true;
                Some(Err(e))
            }
        }
    }
}

/// The smoother record's older chunks in a scratch file (`navfuse::nav::smoother::EpochStore`): the
/// chunks are appended as they come and read back last first for the backward pass. A write or read
/// error is kept in `error`, which the pass checks before it uses the smoothed run.
pub struct FileEpochStore {
    path: PathBuf,
    file: Option<File>,
    /// (offset, length) of each chunk not yet taken back.
    chunks: Vec<(u64, usize)>,
    end: u64,
    error: Arc<Mutex<Option<String>>>,
}

impl FileEpochStore {
    pub fn create(path: &Path, error: Arc<Mutex<Option<String>>>) -> Self {
        let mut s = FileEpochStore {
            path: path.to_path_buf(),
            file: None,
            chunks: Vec::new(),
            end: 0,
            error,
        };
        match std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(path)
        {
            Ok(f) => s.file = Some(f),
            Err(e) => s.fail(&format!("cannot create {}: {e}", path.display())),
        }
        s
    }

    fn fail(&mut self, why: &str) {
        self.file = None;
        if let Ok(mut slot) = self.error.lock() {
            slot.get_or_insert_with(|| why.to_string());
        }
    }
}

impl navfuse::nav::smoother::EpochStore for FileEpochStore {
    fn put(&mut self, chunk: &[u8]) {
        use std::io::{Seek, SeekFrom};
        let Some(f) = self.file.as_mut() else { return };
        let res = f
            .seek(SeekFrom::Start(self.end))
            .and_then(|_| f.write_all(chunk));
        match res {
            Ok(()) => {
                self.chunks.push((self.end, chunk.len()));
                self.end += chunk.len() as u64;
            }
            Err(e) => self.fail(&format!("writing {}: {e}", self.path.display())),
        }
    }

    fn pop(&mut self, buf: &mut Vec<u8>) -> bool {
        use std::io::{Seek, SeekFrom};
        let (Some(f), Some((at, len))) = (self.file.as_mut(), self.chunks.pop()) else {
            return false;
        };
        buf.resize(len, 0);
        match f.seek(SeekFrom::Start(at)).and_then(|_| f.read_exact(buf)) {
            Ok(()) => true,
            Err(e) => {
                self.fail(&format!("reading {} back: {e}", self.path.display()));
                false
            }
        }
    }

    fn lost(&mut self, why: &str) {
        let why = format!("{}: {why}", self.path.display());
        self.fail(&why);
    }
}

impl Drop for FileEpochStore {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use navfuse::sensors::logs::ImuRecord;
    use navfuse::sensors::table::RowError;

    type Item = Result<ImuRecord, RowError>;

    #[test]
    fn items_come_back_as_written_and_a_damaged_file_ends_in_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("imu.spill");
        let items: Vec<Item> = vec![
            Ok(ImuRecord::Rate {
                t_s: 12.345678901234,
                omega_ib_b: Vector3::new(1e-9, -0.5, f64::MIN_POSITIVE),
                f_b: Vector3::new(0.1, 0.2, -9.81),
            }),
            Err(RowError {
                line: 7,
                msg: "column gyro_x: not a number 'x' (ü)".into(),
            }),
            Ok(ImuRecord::Increment {
                t_s: 13.0,
                dtheta_b: Vector3::new(1.0, 2.0, 3.0),
                dvel_b: Vector3::new(-1.0, -2.0, -3.0),
            }),
        ];
        let (spill, w) = Spill::<Item>::create(&path).unwrap();
        let passed: Vec<_> = Tee::new(items.clone().into_iter(), w).collect();
        assert_eq!(passed, items);
        for _ in 0..2 {
            let back: Vec<Item> = spill.read().unwrap().map(|x| x.unwrap()).collect();
            assert_eq!(back, items);
        }
        drop(spill);
        assert!(!path.exists(), "the spill file is removed with the Spill");
        // Cut inside the last item: the first two come back, then the error.
        let (spill, w) = Spill::<Item>::create(&path).unwrap();
        Tee::new(items.clone().into_iter(), w).for_each(drop);
        let len = std::fs::metadata(&path).unwrap().len();
        let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
        f.set_len(len - 3).unwrap();
        let back: Vec<_> = spill.read().unwrap().collect();
        assert_eq!(back.len(), 3);
        assert_eq!(back[0].as_ref().unwrap(), &items[0]);
        assert_eq!(back[1].as_ref().unwrap(), &items[1]);
        assert!(back[2].is_err());
    }

    #[test]
    fn the_epoch_store_gives_its_chunks_back_last_first_and_reports_a_failure() {
        use navfuse::nav::smoother::EpochStore;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("record.spill");
        let error = Arc::new(Mutex::new(None));
        let mut st = FileEpochStore::create(&path, error.clone());
        let chunks: Vec<Vec<u8>> = (0..3u8).map(|k| vec![k; 1000 + k as usize]).collect();
        for c in &chunks {
            st.put(c);
        }
        let mut buf = Vec::new();
        for c in chunks.iter().rev() {
            assert!(st.pop(&mut buf));
            assert_eq!(&buf, c);
        }
        assert!(!st.pop(&mut buf));
        assert!(error.lock().unwrap().is_none());
        st.lost("chunk 7: bad bytes");
        assert!(error.lock().unwrap().as_ref().unwrap().contains("chunk 7"));
        drop(st);
        assert!(!path.exists(), "the file goes with the store");
        // A store that cannot create its file says so.
        let e2 = Arc::new(Mutex::new(None));
        let mut st = FileEpochStore::create(&dir.path().join("no/such/dir/x"), e2.clone());
        st.put(&[1, 2, 3]);
        assert!(!st.pop(&mut buf));
        assert!(
            e2.lock()
                .unwrap()
                .as_ref()
                .unwrap()
                .contains("cannot create")
        );
    }

    #[test]
    fn a_write_error_is_returned_when_the_items_are_read() {
        let dir = tempfile::tempdir().unwrap();
        let (spill, mut w) = Spill::<u64>::create(&dir.path().join("x.spill")).unwrap();
        w.fail(std::io::Error::other("disk full"));
        w.push(&1);
        w.finish();
        assert!(spill.read().is_err_and(|e| e.to_string() == "disk full"));
    }
}
