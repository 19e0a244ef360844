!> HDF5 snapshots and IC files for the standalone program (placeholder, being written).
module asph_snapshot
  use hdf5
  implicit none
  private
end module asph_snapshot
