"""The MCAP log: decimation, the file and its lock, Foxglove schemas, the writer, the recorder, the reader."""
