!> Neighbour search: a cell list on a periodic or walled box, producing a list of pairs.
!>
!> A pair (i, j), i < j, is listed when |x_i - x_j| < max(r_i, r_j), r the per-particle
!> search radius (PHYSICS.md §2.6: the pair-averaged kernel needs j inside either
!> particle's kernel).  Each pair is listed once, by the owner of i: with the particle
!> range [i_lo, i_hi] of an MPI rank the ranks' lists partition the global pair set.
module asph_neighbours
  use asph_kinds, only: dp, max_dim
  use asph_box, only: box_t, min_image
  use asph_errors, only: ERR_INPUT, ERR_STATE, raise_error
  implicit none
  private
  public :: pairs_t, build_pairs

  type :: pairs_t
    integer :: n = 0                    !< number of listed pairs
    integer, allocatable :: i(:), j(:)  !< the pairs, i < j
    integer :: builds = 0               !< how many times the list was built
    integer :: candidates = 0           !< distance tests of the last build (cost measure)
  end type pairs_t

contains

  subroutine build_pairs(box, x, radius, i_lo, i_hi, pairs, ierr)
    type(box_t), intent(in) :: box
    real(dp), intent(in) :: x(:, :)        !< positions (ndim, n)
    real(dp), intent(in) :: radius(:)      !< search radius of each particle
    integer, intent(in) :: i_lo, i_hi      !< particles whose pairs this rank lists
    type(pairs_t), intent(inout) :: pairs
    integer, intent(out) :: ierr

    integer :: n, ndim, d, i, j, k, c, ncell, a1, a2, a3, jj
    integer :: nc(max_dim), ci(max_dim), nlist(max_dim), lists(3, max_dim)
    real(dp) :: rmax, cell(max_dim), dx(max_dim), r2, rr
    integer, allocatable :: cell_of(:), start(:), order(:), fill(:)
    character(len=200) :: text

    ierr = 0
    n = size(x, 2)
    ndim = box%ndim
    rmax = maxval(radius)
    if (.not. (rmax > 0.0_dp) .or. rmax /= rmax) then
      call raise_error(ERR_STATE, 'neighbour search: search radius is not positive and finite', ierr)
      return
    end if
    nc = 1
    cell = 1.0_dp
    do d = 1, ndim
      if (box%periodic .and. rmax >= 0.5_dp*box%size(d)) then
        write(text, '(a,es10.3,a,i0,a,es10.3,a)') 'the kernel radius 3h = ', rmax, &
          ' reaches half the periodic box along axis ', d, ' (size ', box%size(d), &
          '): too few particles for the kernel'
        call raise_error(ERR_INPUT, trim(text), ierr)
        return
      end if
      nc(d) = max(1, min(int(box%size(d)/rmax), 2048))
      cell(d) = box%size(d)/nc(d)
    end do
    ncell = product(nc)

    ! Counting sort of the particles into cells.
    allocate(cell_of(n), start(ncell + 1), order(n), fill(ncell))
    start = 0
    do i = 1, n
      do d = 1, ndim
        ci(d) = min(max(int(x(d, i)/cell(d)), 0), nc(d) - 1)
      end do
      cell_of(i) = cell_index(ci, nc)
      start(cell_of(i) + 1) = start(cell_of(i) + 1) + 1
    end do
    start(1) = 1
    do c = 1, ncell
      start(c + 1) = start(c) + start(c + 1)
    end do
    fill = 0
    do i = 1, n
      c = cell_of(i)
      order(start(c) + fill(c)) = i
      fill(c) = fill(c) + 1
    end do

    if (.not. allocated(pairs%i)) allocate(pairs%i(max(16, 8*n)), pairs%j(max(16, 8*n)))
    pairs%n = 0
    pairs%candidates = 0
    do i = i_lo, i_hi
      do d = 1, max_dim
        ci(d) = 0
        if (d <= ndim) ci(d) = min(max(int(x(d, i)/cell(d)), 0), nc(d) - 1)
        call stencil(ci(d), nc(d), box%periodic, lists(:, d), nlist(d))
      end do
      do a3 = 1, nlist(3)
        do a2 = 1, nlist(2)
          do a1 = 1, nlist(1)
            c = cell_index([lists(a1, 1), lists(a2, 2), lists(a3, 3)], nc)
            do jj = start(c), start(c + 1) - 1
              j = order(jj)
              if (j <= i) cycle
              pairs%candidates = pairs%candidates + 1
              call min_image(box, x(:, i), x(:, j), dx)
              r2 = 0.0_dp
              do k = 1, ndim
                r2 = r2 + dx(k)*dx(k)
              end do
              rr = max(radius(i), radius(j))
              if (r2 < rr*rr) call push(pairs, i, j)
            end do
          end do
        end do
      end do
    end do
    pairs%builds = pairs%builds + 1
  end subroutine build_pairs

  !> Cells adjacent to cell c along one axis, each listed once.
  pure subroutine stencil(c, nc, periodic, list, nlist)
    integer, intent(in) :: c, nc
    logical, intent(in) :: periodic
    integer, intent(out) :: list(3), nlist
    integer :: o, cc
    list = 0
    if (nc < 3) then
      nlist = nc
      do o = 1, nc
        list(o) = o - 1
      end do
      return
    end if
    nlist = 0
    do o = -1, 1
      cc = c + o
      if (periodic) then
        cc = modulo(cc, nc)
      else if (cc < 0 .or. cc >= nc) then
        cycle
      end if
      nlist = nlist + 1
      list(nlist) = cc
    end do
  end subroutine stencil

  integer pure function cell_index(ci, nc)
    integer, intent(in) :: ci(max_dim), nc(max_dim)
    cell_index = 1 + ci(1) + nc(1)*(ci(2) + nc(2)*ci(3))
  end function cell_index

  subroutine push(pairs, i, j)
    type(pairs_t), intent(inout) :: pairs
    integer, intent(in) :: i, j
    integer, allocatable :: tmp(:)
    if (pairs%n == size(pairs%i)) then
      allocate(tmp(2*size(pairs%i)))
      tmp(1:pairs%n) = pairs%i(1:pairs%n)
      call move_alloc(tmp, pairs%i)
      allocate(tmp(2*size(pairs%j)))
      tmp(1:pairs%n) = pairs%j(1:pairs%n)
      call move_alloc(tmp, pairs%j)
    end if
    pairs%n = pairs%n + 1
    pairs%i(pairs%n) = i
    pairs%j(pairs%n) = j
  end subroutine push
end module asph_neighbours
