"""Parameter sweeps: resumable runs of a study on local workers or Dask, and their store."""
