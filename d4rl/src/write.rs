//! Writing: [`Writer`] puts arrays into a new file under D4RL's keys (or any other), creating
//! the groups a key names (`infos/goal` → group `infos`), in the types [`crate::read`] reads back
//! exactly (f32, h5py-compatible booleans).

use std::path::{Path, PathBuf};

use crate::DataError;

/// A D4RL-format HDF5 file being written. Errors are [`DataError::InFile`] naming the file,
/// around a [`DataError::Hdf5`] naming the key (none for the file itself).
#[derive(Debug)]
pub struct Writer {
    file: hdf5::File,
    path: PathBuf,
}

impl Writer {
    /// Creates (or truncates) `path`.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, DataError> {
        let path = path.as_ref().to_path_buf();
        match hdf5::File::create(&path) {
            Ok(file) => Ok(Self { file, path }),
            Err(e) => Err(DataError::hdf5("", e).in_file(path)),
        }
    }

    /// Writes `values` (row-major, `shape` = `[N]` or `[N, width]`) as f32 under `key`.
    pub fn floats(&self, key: &str, shape: &[usize], values: &[f32]) -> Result<&Self, DataError> {
        self.put(key, shape, values)
    }

    /// Writes `values` as a 1-D boolean array (what h5py writes for numpy bool) under `key`.
    pub fn flags(&self, key: &str, values: &[bool]) -> Result<&Self, DataError> {
        self.put(key, &[values.len()], values)
    }

    fn put<T: hdf5::H5Type>(&self, key: &str, shape: &[usize], values: &[T]) -> Result<&Self, DataError> {
        let err = |e| DataError::hdf5(key, e).in_file(&self.path);
        let group = match key.rsplit_once('/') {
            Some((group, _)) if self.file.link_exists(group) => self.file.group(group).map_err(&err)?,
            Some((group, _)) => self.file.create_group(group).map_err(&err)?,
            None => (*self.file).clone(),
        };
        let name = key.rsplit_once('/').map_or(key, |(_, name)| name);
        group.new_dataset::<T>().shape(shape).create(name).map_err(&err)?.write_raw(values).map_err(&err)?;
        Ok(self)
    }

    /// Flushes the file to disk and closes it.
    pub fn finish(self) -> Result<(), DataError> {
        self.file.flush().map_err(|e| DataError::hdf5("", e).in_file(&self.path))
    }
}
