!> MPI: the communicator, this rank's share of the work, and the reductions.
!>
!> Hydro without gravity uses replicated data: every rank holds all particles and each
!> lists and evaluates the pairs of its block of particles [i_lo, i_hi]; the partial sums
!> are added with MPI_Allreduce, so every rank advances the same state.  The same code
!> runs on one rank.  (The PM slabs of the gravity issue will own particles per slab.)
module asph_domain
  use mpi_f08
  use asph_kinds, only: dp
  use asph_errors, only: ERR_INTERNAL, raise_error
  implicit none
  private
  public :: domain_t, domain_init, block_range, sum_across, max_elementwise, min_across, max_across

  type :: domain_t
    type(MPI_Comm) :: comm
    integer :: rank = 0
    integer :: nranks = 1
  end type domain_t

contains

  !> Attach to an existing communicator (given as a Fortran integer handle, as mpi4py's
  !> comm.py2f() returns it).  MPI must already be initialised by the caller.
  subroutine domain_init(dom, fcomm, ierr)
    type(domain_t), intent(out) :: dom
    integer, intent(in) :: fcomm
    integer, intent(out) :: ierr
    logical :: ready
    integer :: e
    ierr = 0
    call MPI_Initialized(ready, e)
    if (.not. ready) then
      call raise_error(ERR_INTERNAL, 'MPI is not initialised (the Python driver must import mpi4py.MPI first)', ierr)
      return
    end if
    dom%comm%MPI_VAL = fcomm
    call MPI_Comm_rank(dom%comm, dom%rank, e)
    call MPI_Comm_size(dom%comm, dom%nranks, e)
  end subroutine domain_init

  !> This rank's contiguous block of n items.
  pure subroutine block_range(dom, n, lo, hi)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: n
    integer, intent(out) :: lo, hi
    lo = (dom%rank*n)/dom%nranks + 1
    hi = ((dom%rank + 1)*n)/dom%nranks
  end subroutine block_range

  !> Element-wise sum over ranks of an array of any rank (the whole array, whatever its
  !> shape: an earlier select-rank version silently skipped rank-3 arrays, the ASPH
  !> velocity-gradient matrices, and gave wrong answers on more than one rank).
  subroutine sum_across(dom, a)
    type(domain_t), intent(in) :: dom
    real(dp), intent(inout), contiguous :: a(..)
    integer :: e
    if (dom%nranks == 1) return
    call MPI_Allreduce(MPI_IN_PLACE, a, size(a), MPI_DOUBLE_PRECISION, MPI_SUM, dom%comm, e)
  end subroutine sum_across

  !> Element-wise maximum over ranks.
  subroutine max_elementwise(dom, a)
    type(domain_t), intent(in) :: dom
    real(dp), intent(inout) :: a(:)
    integer :: e
    if (dom%nranks == 1) return
    call MPI_Allreduce(MPI_IN_PLACE, a, size(a), MPI_DOUBLE_PRECISION, MPI_MAX, dom%comm, e)
  end subroutine max_elementwise

  real(dp) function min_across(dom, x)
    type(domain_t), intent(in) :: dom
    real(dp), intent(in) :: x
    integer :: e
    min_across = x
    if (dom%nranks > 1) call MPI_Allreduce(x, min_across, 1, MPI_DOUBLE_PRECISION, MPI_MIN, dom%comm, e)
  end function min_across

  real(dp) function max_across(dom, x)
    type(domain_t), intent(in) :: dom
    real(dp), intent(in) :: x
    integer :: e
    max_across = x
    if (dom%nranks > 1) call MPI_Allreduce(x, max_across, 1, MPI_DOUBLE_PRECISION, MPI_MAX, dom%comm, e)
  end function max_across
end module asph_domain
