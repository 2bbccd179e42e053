"""Output of results: parallel HDF5 + XDMF time series that ParaView opens (``plexem.io.xdmf``)."""
