//! Writing: [`Writer`] puts arrays into a new file under D4RL's keys (or any other), creating
//! the groups a key names (`infos/goal` → group `infos`), in the types [`crate::read`] reads back
//! exactly (f32, h5py-compatible booleans).

use std::path::Path;

use crate::D4rlError;

/// A D4RL-format HDF5 file being written. Errors name the key (none for the file itself).
#[derive(Debug)]
pub struct Writer {
    file: hdf5::File,
}

impl Writer {
    /// Creates (or truncates) `path`.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, D4rlError> {
        Ok(Self { file: hdf5::File::create(path).map_err(D4rlError::hdf5(""))? })
    }

    /// Writes `values` (row-major, `shape` = `[N]` or `[N, width]`) as f32 under `key`.
    pub fn floats(&self, key: &str, shape: &[usize], values: &[f32]) -> Result<&Self, D4rlError> {
        self.put(key, shape, values)
    }

    /// Writes `values` as a 1-D boolean array (what h5py writes for numpy bool) under `key`.
    pub fn flags(&self, key: &str, values: &[bool]) -> Result<&Self, D4rlError> {
        self.put(key, &[values.len()], values)
    }

    fn put<T: hdf5::H5Type>(&self, key: &str, shape: &[usize], values: &[T]) -> Result<&Self, D4rlError> {
        let err = D4rlError::hdf5(key);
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
    pub fn finish(self) -> Result<(), D4rlError> {
        self.file.flush().map_err(D4rlError::hdf5(""))
    }
}
