//! The store's files: the MCAP file being written, rotation, and appending one record.

use super::*;

impl RobotStore {
    pub(super) fn writer(&mut self) -> Result<&mut OpenFile, StoreError> {
        if self
            .file
            .as_ref()
            .is_some_and(|f| f.records >= self.rotate_after)
        {
            self.finish()?;
            self.retain_after_rotation();
        }
        if self.file.is_none() {
            let path = self.dir.join(format!("data-{:06}.mcap", self.next_file));
            self.current_file = self.next_file;
            self.next_file += 1;
            let file = File::create(&path).map_err(io(&path))?;
            let mut writer = mcap::WriteOptions::new()
                .use_chunks(false)
                .profile("sentinel")
                .create(BufWriter::new(file))
                .map_err(mcap_err(&path))?;
            let meta = BTreeMap::new();
            let torque = writer
                .add_channel(0, TORQUE, "sentinel/v1", &meta)
                .map_err(mcap_err(&path))?;
            let alarm = writer
                .add_channel(0, ALARM, "sentinel/v1", &meta)
                .map_err(mcap_err(&path))?;
            writer.flush().map_err(mcap_err(&path))?;
            self.file = Some(OpenFile {
                path,
                writer,
                torque,
                alarm,
                records: 0,
                sequence: 0,
            });
        }
        Ok(self.file.as_mut().expect("opened just above"))
    }

    pub(super) fn append(
        &mut self,
        alarm: bool,
        log_time: u64,
        raw: &[u8],
    ) -> Result<(), StoreError> {
        let written = self.try_append(alarm, log_time, raw);
        if written.is_err() {
            // The file may now end in a torn record: abandon it (never finish it, which would
            // write after the tear) so the next record starts a new file and stays readable.
            if let Some(f) = self.file.take() {
                tracing::warn!(path = %f.path.display(), "store file abandoned after a failed write");
                // Without its summary, and without flushing what is still buffered.
                drop(f.writer.into_inner().into_parts());
            }
            self.write_failures += 1;
        }
        written
    }

    pub(super) fn try_append(
        &mut self,
        alarm: bool,
        log_time: u64,
        raw: &[u8],
    ) -> Result<(), StoreError> {
        let f = self.writer()?;
        let header = MessageHeader {
            channel_id: if alarm { f.alarm } else { f.torque },
            sequence: f.sequence,
            log_time,
            publish_time: log_time,
        };
        f.writer
            .write_to_known_channel(&header, raw)
            .map_err(mcap_err(&f.path))?;
        // Unchunked: flush puts the record in the file now, not at the next rotation.
        f.writer.flush().map_err(mcap_err(&f.path))?;
        f.sequence += 1;
        f.records += 1;
        Ok(())
    }
}
