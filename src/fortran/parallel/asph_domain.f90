!> MPI: the communicator, the slabs that decide which rank owns which particle, the
!> reductions, and agreeing on an error.
!>
!> Slab decomposition (PHYSICS.md §9.5): rank r owns the particles whose coordinate along
!> the slab axis (the last coordinate: x in 1D, y in 2D, z in 3D, the axis FFTW-MPI
!> distributes) lies in [edges(r), edges(r+1)).  With PM gravity the edges are the PM's slab
!> planes, so a rank's particles deposit into its own mesh planes; without it the box is cut
!> into equal slabs.  asph_exchange moves particles between ranks and builds the halos.
!> The same code runs on one rank (one slab, the whole box).
module asph_domain
  use mpi_f08
  use asph_kinds, only: dp, i8, msg_len
  use asph_errors, only: ERR_INTERNAL, raise_error, last_error_message, last_error_code, &
                         error_facts_t, last_error_facts, set_error_facts
  implicit none
  private
  public :: domain_t, domain_init, min_across, max_across, &
            set_slabs, owner_of, slab_distance, agree_on_error, all_across, &
            allgather_reals, sum_across, range_across, min_with_facts, sum_ints_across, minloc_across

  type :: domain_t
    type(MPI_Comm) :: comm
    integer :: rank = 0
    integer :: nranks = 1
    integer :: axis = 1                   !< the slab axis (the last coordinate)
    real(dp) :: length = 1.0_dp           !< the box's extent along the slab axis
    logical :: periodic = .true.          !< the box is periodic (slab distances wrap)
    real(dp), allocatable :: edges(:)     !< (0:nranks): rank r owns [edges(r), edges(r+1))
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
    call set_slabs(dom, 1, 1.0_dp, .true.)
  end subroutine domain_init

  !> The slabs along `axis` of a box of extent `length`: at the fractions `planes(r)/n_planes`
  !> of the box when given (the PM's first plane of each rank, 0:nranks-1), else equal.
  subroutine set_slabs(dom, axis, length, periodic, planes, n_planes)
    type(domain_t), intent(inout) :: dom
    integer, intent(in) :: axis
    real(dp), intent(in) :: length
    logical, intent(in) :: periodic
    integer, intent(in), optional :: planes(0:), n_planes
    integer :: r
    dom%axis = axis
    dom%length = length
    dom%periodic = periodic
    if (allocated(dom%edges)) deallocate(dom%edges)
    allocate(dom%edges(0:dom%nranks))
    do r = 0, dom%nranks - 1
      if (present(planes) .and. present(n_planes)) then
        dom%edges(r) = length*real(planes(r), dp)/real(n_planes, dp)
      else
        dom%edges(r) = length*real(r, dp)/real(dom%nranks, dp)
      end if
    end do
    dom%edges(dom%nranks) = length
  end subroutine set_slabs

  !> The rank owning coordinate xa along the slab axis (positions are wrapped into [0, L),
  !> or lie in [0, L] between walls: the top wall belongs to the last slab).
  pure integer function owner_of(dom, xa) result(r)
    type(domain_t), intent(in) :: dom
    real(dp), intent(in) :: xa
    integer :: lo, hi, mid
    lo = 0
    hi = dom%nranks - 1
    do while (lo < hi)               ! the last r with edges(r) <= xa
      mid = (lo + hi + 1)/2
      if (dom%edges(mid) <= xa) then
        lo = mid
      else
        hi = mid - 1
      end if
    end do
    r = lo
  end function owner_of

  !> Distance along the slab axis from xa to the slab of rank r (0 inside it; through the
  !> periodic boundary if that is shorter).
  pure real(dp) function slab_distance(dom, r, xa) result(d)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: r
    real(dp), intent(in) :: xa
    d = gap(xa)
    if (dom%periodic) d = min(d, gap(xa + dom%length), gap(xa - dom%length))
  contains
    pure real(dp) function gap(y)
      real(dp), intent(in) :: y
      gap = max(dom%edges(r) - y, 0.0_dp, y - dom%edges(r + 1))
    end function gap
  end function slab_distance

  !> After a step that can fail on some ranks only: every rank returns the same ierr, and
  !> the message of the lowest failing rank (prefixed with the rank when there are several).
  !> Collective; one small reduction when nothing failed.
  subroutine agree_on_error(dom, ierr)
    type(domain_t), intent(in) :: dom
    integer, intent(inout) :: ierr
    integer :: first, mine, e, code, dummy
    character(len=msg_len) :: text
    character(len=16) :: prefix
    type(error_facts_t) :: f
    if (dom%nranks == 1) return
    mine = huge(1)
    if (ierr /= 0) mine = dom%rank
    call MPI_Allreduce(mine, first, 1, MPI_INTEGER, MPI_MIN, dom%comm, e)
    if (first == huge(1)) return
    code = ierr
    text = ''
    if (dom%rank == first) then
      code = last_error_code()
      text = last_error_message()
    end if
    call MPI_Bcast(code, 1, MPI_INTEGER, first, dom%comm, e)
    call MPI_Bcast(text, msg_len, MPI_CHARACTER, first, dom%comm, e)
    if (dom%rank == first) f = last_error_facts()
    call MPI_Bcast(f%step, 1, MPI_INTEGER8, first, dom%comm, e)
    call MPI_Bcast(f%particle, 1, MPI_INTEGER8, first, dom%comm, e)
    call MPI_Bcast(f%dt, 1, MPI_DOUBLE_PRECISION, first, dom%comm, e)
    call MPI_Bcast(f%criterion, len(f%criterion), MPI_CHARACTER, first, dom%comm, e)
    call MPI_Bcast(f%quantity, len(f%quantity), MPI_CHARACTER, first, dom%comm, e)
    write(prefix, '(a,i0,a)') 'rank ', first, ': '
    call raise_error(code, trim(prefix)//trim(text), dummy)
    call set_error_facts(f)
    ierr = code
  end subroutine agree_on_error

  !> Every rank's array a, concatenated in rank order on every rank; `offset`: where this
  !> rank's part starts (0-based).  Collective.
  subroutine allgather_reals(dom, a, all, offset)
    type(domain_t), intent(in) :: dom
    real(dp), intent(in) :: a(:)
    real(dp), allocatable, intent(out) :: all(:)
    integer, intent(out) :: offset
    integer, allocatable :: cnt(:), dsp(:)
    integer :: q, e
    offset = 0
    if (dom%nranks == 1) then
      all = a
      return
    end if
    allocate(cnt(0:dom%nranks - 1), dsp(0:dom%nranks - 1))
    call MPI_Allgather(size(a), 1, MPI_INTEGER, cnt, 1, MPI_INTEGER, dom%comm, e)
    dsp(0) = 0
    do q = 1, dom%nranks - 1
      dsp(q) = dsp(q - 1) + cnt(q - 1)
    end do
    offset = dsp(dom%rank)
    allocate(all(sum(cnt)))
    call MPI_Allgatherv(a, size(a), MPI_DOUBLE_PRECISION, all, cnt, dsp, MPI_DOUBLE_PRECISION, dom%comm, e)
  end subroutine allgather_reals

  !> .true. on every rank when `flag` is .true. on every rank.
  logical function all_across(dom, flag) result(all_true)
    type(domain_t), intent(in) :: dom
    logical, intent(in) :: flag
    integer :: e
    all_true = flag
    if (dom%nranks > 1) call MPI_Allreduce(flag, all_true, 1, MPI_LOGICAL, MPI_LAND, dom%comm, e)
  end function all_across

  real(dp) function min_across(dom, x)
    type(domain_t), intent(in) :: dom
    real(dp), intent(in) :: x
    integer :: e
    min_across = x
    if (dom%nranks > 1) call MPI_Allreduce(x, min_across, 1, MPI_DOUBLE_PRECISION, MPI_MIN, dom%comm, e)
  end function min_across

  integer function sum_across(dom, k)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: k
    integer :: e
    sum_across = k
    if (dom%nranks > 1) call MPI_Allreduce(k, sum_across, 1, MPI_INTEGER, MPI_SUM, dom%comm, e)
  end function sum_across

  !> The elementwise smallest (lo) and largest (hi) of `a` over the ranks.  Collective.
  subroutine range_across(dom, a, lo, hi)
    type(domain_t), intent(in) :: dom
    real(dp), intent(in) :: a(:)
    real(dp), intent(out) :: lo(size(a)), hi(size(a))
    integer :: e
    lo = a
    hi = a
    if (dom%nranks == 1) return
    call MPI_Allreduce(a, lo, size(a), MPI_DOUBLE_PRECISION, MPI_MIN, dom%comm, e)
    call MPI_Allreduce(a, hi, size(a), MPI_DOUBLE_PRECISION, MPI_MAX, dom%comm, e)
  end subroutine range_across

  !> x becomes the smallest x over the ranks, and `tag` and `id` the values of the rank that
  !> holds it (the lowest such rank on a tie): a minimum and what set it, the same
  !> everywhere.  Collective.
  subroutine min_with_facts(dom, x, tag, id)
    type(domain_t), intent(in) :: dom
    real(dp), intent(inout) :: x
    integer, intent(inout) :: tag
    integer(i8), intent(inout) :: id
    real(dp) :: pair(2), best(2)
    integer :: e, owner
    if (dom%nranks == 1) return
    pair = [x, real(dom%rank, dp)]
    call MPI_Allreduce(pair, best, 1, MPI_2DOUBLE_PRECISION, MPI_MINLOC, dom%comm, e)
    x = best(1)
    owner = nint(best(2))
    call MPI_Bcast(tag, 1, MPI_INTEGER, owner, dom%comm, e)
    call MPI_Bcast(id, 1, MPI_INTEGER8, owner, dom%comm, e)
  end subroutine min_with_facts

  !> a becomes its elementwise sum over the ranks (counts, histograms).  Collective.
  subroutine sum_ints_across(dom, a)
    type(domain_t), intent(in) :: dom
    integer, intent(inout) :: a(:)
    integer :: e
    if (dom%nranks > 1) call MPI_Allreduce(MPI_IN_PLACE, a, size(a), MPI_INTEGER, MPI_SUM, dom%comm, e)
  end subroutine sum_ints_across

  !> pair = (value, tag) becomes the pair of the smallest value over the ranks (the smallest
  !> tag on a tie: MPI's MINLOC), the same everywhere.  Collective.
  subroutine minloc_across(dom, pair)
    type(domain_t), intent(in) :: dom
    real(dp), intent(inout) :: pair(2)
    real(dp) :: best(2)
    integer :: e
    if (dom%nranks == 1) return
    call MPI_Allreduce(pair, best, 1, MPI_2DOUBLE_PRECISION, MPI_MINLOC, dom%comm, e)
    pair = best
  end subroutine minloc_across

  real(dp) function max_across(dom, x)
    type(domain_t), intent(in) :: dom
    real(dp), intent(in) :: x
    integer :: e
    max_across = x
    if (dom%nranks > 1) call MPI_Allreduce(x, max_across, 1, MPI_DOUBLE_PRECISION, MPI_MAX, dom%comm, e)
  end function max_across
end module asph_domain
