program asphpm
  use mpi_f08
  implicit none
  integer :: e
  call MPI_Init(e)
  call MPI_Finalize(e)
end program asphpm
