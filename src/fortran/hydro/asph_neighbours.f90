!> Neighbour search: a cell list on a periodic or walled box, producing a list of pairs.
!>
!> A pair is listed when |x_i - x_j| < max(r_i, r_j), r the per-particle search radius
!> (PHYSICS.md §2.6: the pair-averaged kernel needs j inside either particle's kernel).
!> Each pair is listed exactly once, by the particle with the larger radius (the lower
!> index on a tie); with the particle range [i_lo, i_hi] of an MPI rank the ranks' lists
!> partition the global pair set.  Cells are sized by half the median radius;
!> a particle with a larger radius scans more cells, and cells farther than its radius
!> are skipped.
!>
!> Reuse (namelist group `&neighbours`, PHYSICS.md §3.6): the list is built with radii
!> r_i = 3 h_i (1 + skin) and stays complete while every particle satisfies
!> 3 h_i(now) + 2 d_max <= r_i, d_max the largest displacement since the build: a pair
!> outside the list was farther apart than max(r_i, r_j) at the build and can have
!> closed by at most 2 d_max.
module asph_neighbours
  use asph_kinds, only: dp, i8, max_dim, msg_len
  use asph_box, only: box_t, min_image
  use asph_errors, only: ERR_INPUT, ERR_STATE, raise_error
  use asph_matrix, only: inverse, sym_quadratic
  implicit none
  private
  public :: pairs_t, neighbour_params_t, read_neighbours_nml, write_neighbours_nml, &
            build_pairs, pairs_still_complete, max_displacement2, count_reuse, active_pairs, &
            rebuild_rows, widen_failing, test_still_valid

  type :: neighbour_params_t
    real(dp) :: skin = 0.2_dp      !< search radius 3h (1 + skin)
    integer :: max_reuse = 50      !< rebuild at the latest after this many reuses
  end type neighbour_params_t

  type :: pairs_t
    integer :: n = 0                    !< number of listed pairs
    integer, allocatable :: i(:), j(:)  !< the pairs (i is the lister, j the other)
    integer :: builds = 0               !< how many times the list was built
    integer :: reuses = 0               !< reuses since the last build
    integer :: total_reuses = 0         !< reuses over the run
    integer :: candidates = 0           !< distance tests of the last build (cost measure)
    real(dp), allocatable :: x_build(:, :)  !< positions at the build
    real(dp), allocatable :: r_build(:)     !< search radii of the build
    real(dp), allocatable :: m_build(:, :, :) !< ASPH: metrics of the build
    real(dp) :: eta_build = 0.0_dp            !< ASPH: eta_cut of the build
    real(dp) :: median_build = 0.0_dp         !< the median search radius of the build
    ! time bins: each particle's pairs (CSR rows over the list), so that a pass over the
    ! active particles visits their pairs only (active_pairs)
    integer :: version = 0                    !< changes whenever the list changes
    integer :: rows_version = -1              !< the version the rows index
    integer, allocatable :: row_start(:)      !< particle p's entries: row_start(p) ... row_start(p+1)-1
    integer, allocatable :: row_pair(:)       !< the pair indices, ascending within a row
    real(dp), allocatable :: e_build(:)       !< the largest half-width of each build kernel's box
    integer :: partial = 0                    !< partial rebuilds (rebuild_rows) over the run
    integer(i8) :: rows_rebuilt = 0           !< particles re-searched by them
    integer, allocatable :: sub(:)            !< active_pairs' last subset (for `key`)
    integer :: nsub = 0
    integer :: sub_version = -1
    integer(i8) :: sub_key = -1
    ! time bins: the last completeness test that passed (pairs_still_complete's `key`), so
    ! that a second test at the same positions and list retests only the changed kernels
    real(dp), allocatable :: close(:)         !< its close(i): how far an unlisted pair of i can have closed
    real(dp) :: test_d2max = 0.0_dp           !< its d2max
    integer :: test_version = -1              !< the list's version it passed for (-1: none)
    integer(i8) :: test_key = -1              !< the caller's key of its positions
  end type pairs_t

contains

  subroutine read_neighbours_nml(unit, p, ierr)
    integer, intent(in) :: unit
    type(neighbour_params_t), intent(inout) :: p
    integer, intent(out) :: ierr
    real(dp) :: skin
    integer :: max_reuse, ios
    character(len=msg_len) :: iom
    namelist /neighbours/ skin, max_reuse
    skin = p%skin
    max_reuse = p%max_reuse
    ierr = 0
    rewind(unit)
    read(unit, nml=neighbours, iostat=ios, iomsg=iom)
    if (ios > 0) then
      call raise_error(ERR_INPUT, 'scene group &neighbours: '//trim(iom), ierr)
      return
    end if
    if (.not. (skin >= 0.0_dp .and. skin <= 1.0_dp) .or. max_reuse < 0) then
      call raise_error(ERR_INPUT, 'scene group &neighbours: skin must lie in [0, 1] and max_reuse >= 0', ierr)
      return
    end if
    p = neighbour_params_t(skin, max_reuse)
  end subroutine read_neighbours_nml

  subroutine write_neighbours_nml(unit, p)
    integer, intent(in) :: unit
    type(neighbour_params_t), intent(in) :: p
    real(dp) :: skin
    integer :: max_reuse
    namelist /neighbours/ skin, max_reuse
    skin = p%skin
    max_reuse = p%max_reuse
    write(unit, nml=neighbours)
  end subroutine write_neighbours_nml

  !> The largest squared displacement of the particles x since the list was built (the
  !> caller takes the maximum over ranks: a pair can close by the displacements of both).
  real(dp) function max_displacement2(box, x, pairs) result(d2max)
    type(box_t), intent(in) :: box
    real(dp), intent(in) :: x(:, :)
    type(pairs_t), intent(in) :: pairs
    integer :: i
    real(dp) :: dx(max_dim)
    d2max = 0.0_dp
    if (.not. allocated(pairs%x_build)) return
    if (size(pairs%x_build, 2) /= size(x, 2)) return
    dx = 0.0_dp
    do i = 1, size(x, 2)
      call image_of(box, x(:, i), pairs%x_build(:, i), dx)
      d2max = max(d2max, sum(dx(1:box%ndim)**2))
    end do
  end function max_displacement2

  !> Whether the last completeness test passed at the positions and list `key` names
  !> (time bins: the caller's count of ticks; positions change only with it) and the list
  !> is unchanged since: then a second test need retest only the particles whose kernels
  !> changed (pairs_still_complete's `active`), with its d2max (pairs%test_d2max).
  logical function test_still_valid(pairs, key) result(valid)
    type(pairs_t), intent(in) :: pairs
    integer(i8), intent(in) :: key
    valid = key == pairs%test_key .and. pairs%test_version == pairs%version .and. allocated(pairs%close)
  end function test_still_valid

  !> The minimum image of two points inside the box, here so that the compiler inlines it
  !> into the per-tick loops of this module (gfortran inlines nothing across modules).
  !> Both lie in [0, L), so |dx| < L and one shift by L suffices: min_image's value
  !> (dx - L anint(dx/L)) without the call to round, except exactly at |dx| = L/2, where
  !> either image is as far and no kernel reaches (they stay below L/2).
  pure subroutine image_of(box, xi, xj, dx)
    type(box_t), intent(in) :: box
    real(dp), intent(in) :: xi(:), xj(:)
    real(dp), intent(inout) :: dx(:)
    integer :: d
    do d = 1, box%ndim
      dx(d) = xi(d) - xj(d)
      if (box%periodic) then
        if (dx(d) > 0.5_dp*box%size(d)) then
          dx(d) = dx(d) - box%size(d)
        else if (dx(d) < -0.5_dp*box%size(d)) then
          dx(d) = dx(d) + box%size(d)
        end if
      end if
    end do
  end subroutine image_of

  !> May the list be used for kernel radii `cut` at positions x, given the largest squared
  !> displacement d2max of any particle (on any rank) since the build?  No side effects:
  !> the caller counts the reuse (count_reuse) once every rank agrees.
  !> ASPH (`gmap`, `h_lo` given, list built with metrics): a pair left out had
  !> |G_k,b x_b| >= eta_b for both particles k at the build; now |G_k x| >= eta_b / c_k
  !> - 2 d_max / h_lo,k with c_k = |G_k,b G_k^-1| (the shape change), which must stay
  !> >= eta_max = 3 for every particle.
  !> `local` (time bins): the closing of a pair is bounded by the largest relative
  !> displacement |delta_i - delta_j| of i and the particles j whose build positions lay
  !> within cut_i + d_i + d_max of particle i's (local_displacements) instead of 2 d_max:
  !> only those can have entered its kernel.  That bound is never above 2 d_max and the
  !> test is monotone in it, so it is computed only where 2 d_max fails (and for the
  !> active particles, whose close a retest reuses): the same verdicts, for less work.  Near a strong shock the fast gas far from the
  !> smallest kernels, and gas carried along as a whole, no longer force a rebuild.
  !> `fail` (time bins, one rank): every particle is tested and fail(i) says whether
  !> particle i's own test fails (all .true. when the list as a whole cannot be reused), so
  !> that only those are re-searched (rebuild_rows).
  !> `active` (time bins): only the pairs with an active member are summed, so only the
  !> particles whose kernels can hold such a pair are tested (needed_by_active: the active
  !> ones and those with an active particle within their reach cut); fail(i) = .false. for
  !> the others.  Particle i's test is a function of the present state and the build states
  !> alone, and the list's invariant (an unlisted pair lies outside both build kernels) is
  !> kept by every build, so a particle left out now is tested whenever it matters again.
  !> At a block's end every particle is active and the whole list is tested.
  !> `key` (time bins: the caller's count of ticks, which names the positions): a test that
  !> passes is remembered with its close(i) and the list's version.  A second test with the
  !> same key (test_still_valid): the positions, the list and so close(i) are those of that
  !> test, which every needed particle passed, and only the active particles' kernels (cut,
  !> gmap, h_lo) have changed since, so the set of needed particles is the same and only the
  !> active ones are retested.  The time bins' force pass: only the active particles'
  !> kernels changed since the density pass's test.
  logical function pairs_still_complete(box, p, x, cut, pairs, d2max, gmap, h_lo, local, fail, key, active) &
      result(ok)
    type(box_t), intent(in) :: box
    type(neighbour_params_t), intent(in) :: p
    real(dp), intent(in) :: x(:, :), cut(:), d2max
    type(pairs_t), intent(inout) :: pairs
    real(dp), intent(in), optional :: gmap(:, :, :), h_lo(:)
    logical, intent(in), optional :: local
    logical, allocatable, intent(inout), optional :: fail(:)
    integer(i8), intent(in), optional :: key
    logical, intent(in), optional :: active(:)
    integer :: i, nd
    real(dp) :: hinv(max_dim, max_dim), a(max_dim, max_dim)
    real(dp), allocatable :: close(:), c2(:)
    logical, allocatable :: tested(:), exact(:), inv_ok(:)
    logical :: retest, ellip
    ok = .false.
    retest = .false.
    if (present(active) .and. present(key)) retest = test_still_valid(pairs, key) .and. size(active) == size(cut)
    if (present(fail)) then
      if (allocated(fail)) deallocate(fail)
      allocate(fail(size(cut)))
      fail = .true.
    end if
    if (.not. allocated(pairs%r_build)) return
    if (size(pairs%r_build) /= size(cut) .or. pairs%reuses >= p%max_reuse) return
    if (present(gmap) .neqv. allocated(pairs%m_build)) return
    if (size(pairs%x_build, 2) /= size(x, 2)) return
    ellip = present(gmap) .and. present(h_lo)
    if (retest) then
      tested = active
      call move_alloc(pairs%close, close)
    else if (present(active)) then
      call needed_by_active(box, x, cut, pairs%median_build, active, tested)
    else
      allocate(tested(size(cut)))
      tested = .true.
    end if
    if (ellip) then                  ! the shape change c^2 = |G_b G^-1|^2 of each tested kernel
      nd = box%ndim
      allocate(c2(size(cut)), inv_ok(size(cut)))
      c2 = 1.0_dp
      inv_ok = .true.
      do i = 1, size(cut)
        if (.not. tested(i)) cycle
        if (nd == 1) then            ! c^2 = M_b / M
          c2(i) = pairs%m_build(1, 1, i)/(gmap(1, 1, i)*gmap(1, 1, i))
        else
          call inverse(nd, gmap(:, :, i), hinv(1:nd, 1:nd), inv_ok(i), 0.0_dp)
          a(1:nd, 1:nd) = matmul(hinv(1:nd, 1:nd), matmul(pairs%m_build(:, :, i), hinv(1:nd, 1:nd)))
          c2(i) = largest_eigenvalue(nd, a(1:nd, 1:nd))
        end if
      end do
    end if
    if (.not. retest) then
      allocate(close(size(cut)))
      close = 2.0_dp*sqrt(d2max)     ! how far an unlisted pair of i can have closed
      if (present(local)) then
        if (local) then
          ! the local bound (<= 2 d_max) only where 2 d_max fails, and for the active
          ! particles (a retest must see the same close as this test): the same verdicts
          allocate(exact(size(cut)))
          do i = 1, size(cut)
            exact(i) = tested(i) .and. fails(i)
            if (present(active)) exact(i) = exact(i) .or. active(i)
          end do
          if (any(exact)) call local_displacements(box, x, cut, pairs, sqrt(d2max), close, exact)
        end if
      end if
    end if
    ok = .true.
    do i = 1, size(cut)
      if (.not. tested(i)) then
        if (present(fail)) fail(i) = .false.
        cycle
      end if
      if (fails(i)) then
        ok = .false.
        if (.not. present(fail)) exit
      else if (present(fail)) then
        fail(i) = .false.
      end if
    end do
    pairs%test_version = -1
    if (present(key) .and. ok) then  ! remembered for a second test at these positions
      pairs%test_key = key
      pairs%test_version = pairs%version
      pairs%test_d2max = d2max
      call move_alloc(close, pairs%close)
    end if
  contains
    !> Particle i's own test fails with its present close(i): an unlisted pair may lie
    !> inside its kernel (ASPH: eta_b / c - close / h_lo < eta_max = 3; SPH: cut + close
    !> beyond the build radius).
    logical function fails(i)
      integer, intent(in) :: i
      if (ellip) then
        fails = .not. inv_ok(i) .or. pairs%eta_build/sqrt(c2(i)) - close(i)/h_lo(i) < 3.0_dp
      else
        fails = cut(i) + close(i) > pairs%r_build(i)
      end if
    end function fails
  end function pairs_still_complete

  !> Time bins: need(i) for the particles whose own completeness test the pairs with an
  !> active member need: the active ones (pairs inside their kernels) and every particle
  !> with an active particle within its reach cut(i) of its present position (pairs inside
  !> its kernel with an active member).  A grid of cells (side: the median build radius, at
  !> least a few particles' spacing) marks the cells holding an active particle; particle i
  !> looks at the cells its ball touches, or, where that spans more than 5 cells per axis,
  !> is tested anyway.
  subroutine needed_by_active(box, x, cut, median, active, need)
    type(box_t), intent(in) :: box
    real(dp), intent(in) :: x(:, :), cut(:), median
    logical, intent(in) :: active(:)
    logical, allocatable, intent(out) :: need(:)
    integer :: n, nd, i, d, c, a1, a2, a3, reach
    integer :: nc(max_dim), ci(max_dim), lo(max_dim), hi(max_dim), cc(max_dim)
    real(dp) :: cell(max_dim), side
    logical, allocatable :: marked(:)
    logical :: wide, inside
    n = size(x, 2)
    nd = box%ndim
    allocate(need(n))
    need = active
    if (n == 0 .or. all(active)) return
    side = max(median, (product(box%size(1:nd))/(8.0_dp*n))**(1.0_dp/nd))
    nc = 1
    cell = 1.0_dp
    do d = 1, nd
      nc(d) = max(1, min(int(box%size(d)/side), 100000))
      cell(d) = box%size(d)/nc(d)
    end do
    allocate(marked(product(nc)))
    marked = .false.
    ci = 0
    do i = 1, n
      if (.not. active(i)) cycle
      do d = 1, nd
        ci(d) = min(max(int(x(d, i)/cell(d)), 0), nc(d) - 1)
      end do
      marked(cell_index(ci, nc)) = .true.
    end do
    do i = 1, n
      if (need(i)) cycle
      wide = .false.
      lo = 0
      hi = 0
      do d = 1, nd
        reach = ceiling(cut(i)/cell(d))
        if (2*reach + 1 > 5 .or. 2*reach + 1 > nc(d)) wide = .true.
        ci(d) = min(max(int(x(d, i)/cell(d)), 0), nc(d) - 1)
        lo(d) = ci(d) - reach
        hi(d) = ci(d) + reach
      end do
      if (wide) then
        need(i) = .true.
        cycle
      end if
      do a3 = lo(3), hi(3)
        do a2 = lo(2), hi(2)
          do a1 = lo(1), hi(1)
            cc = [a1, a2, a3]
            inside = .true.
            do d = 1, nd
              if (box%periodic) then
                cc(d) = wrap_cell(cc(d), nc(d))
              else if (cc(d) < 0 .or. cc(d) >= nc(d)) then
                inside = .false.
              end if
            end do
            if (.not. inside) cycle
            c = cell_index(cc, nc)
            if (marked(c)) need(i) = .true.
          end do
        end do
      end do
    end do
  end subroutine needed_by_active

  !> close(i): how far an unlisted pair of i can have closed, max_j |delta_i - delta_j|
  !> over the particles j built within cut_i + d_i + d_max of it (delta the displacement
  !> vector since the particle's own build, d = |delta|): the separation of two particles
  !> changes by their relative displacement only, so a flow that carries a region along
  !> does not fail it.  A grid of cells on the build positions holds each cell's box of
  !> displacement vectors; the farthest corner of it bounds |delta_i - delta_j|.  Where
  !> that ball spans more than 5 cells per axis, or reaches beyond the largest build
  !> radius (under MPI the halo is complete only that far), close(i) = d_i + d_max.
  subroutine local_displacements(box, x, cut, pairs, dmax, close, tested)
    type(box_t), intent(in) :: box
    real(dp), intent(in) :: x(:, :), cut(:), dmax
    type(pairs_t), intent(in) :: pairs
    real(dp), intent(inout) :: close(:)
    logical, intent(in) :: tested(:)    !< close(i) of these only (the others are not used)
    integer :: n, nd, i, d, c, a1, a2, a3, reach
    integer :: nc(max_dim), ci(max_dim), lo(max_dim), hi(max_dim), cc(max_dim)
    real(dp) :: cell(max_dim), dx(max_dim), side, ball, r_max, rel2, far
    real(dp), allocatable :: disp(:), dvec(:, :), box_lo(:, :), box_hi(:, :)
    integer, allocatable :: cell_of(:)
    logical :: fallback
    n = size(x, 2)
    nd = box%ndim
    if (n == 0) return
    allocate(disp(n), cell_of(n), dvec(nd, n))
    dx = 0.0_dp
    do i = 1, n
      call image_of(box, x(:, i), pairs%x_build(:, i), dx)
      dvec(:, i) = dx(1:nd)
      disp(i) = sqrt(sum(dx(1:nd)**2))
    end do
    r_max = maxval(pairs%r_build)
    side = max(pairs%median_build, (product(box%size(1:nd))/(8.0_dp*n))**(1.0_dp/nd))
    nc = 1
    cell = 1.0_dp
    do d = 1, nd
      nc(d) = max(1, min(int(box%size(d)/side), 100000))
      cell(d) = box%size(d)/nc(d)
    end do
    allocate(box_lo(nd, product(nc)), box_hi(nd, product(nc)))
    box_lo = huge(1.0_dp)            ! empty cells: lo > hi
    box_hi = -huge(1.0_dp)
    do i = 1, n
      ci = 0
      do d = 1, nd
        ci(d) = min(max(int(pairs%x_build(d, i)/cell(d)), 0), nc(d) - 1)
      end do
      c = cell_index(ci, nc)
      cell_of(i) = c
      box_lo(:, c) = min(box_lo(:, c), dvec(:, i))
      box_hi(:, c) = max(box_hi(:, c), dvec(:, i))
    end do
    do i = 1, n
      if (.not. tested(i)) cycle
      ball = cut(i) + disp(i) + dmax
      fallback = ball > r_max
      lo = 0
      hi = 0
      ci = 0
      do d = 1, nd
        reach = ceiling(ball/cell(d))
        if (2*reach + 1 > 5 .or. 2*reach + 1 > nc(d)) fallback = .true.
        ci(d) = min(max(int(pairs%x_build(d, i)/cell(d)), 0), nc(d) - 1)
        lo(d) = ci(d) - reach
        hi(d) = ci(d) + reach
      end do
      if (fallback) then
        close(i) = disp(i) + dmax
        cycle
      end if
      far = 0.0_dp
      do a3 = lo(3), hi(3)
        do a2 = lo(2), hi(2)
          do a1 = lo(1), hi(1)
            cc = [a1, a2, a3]
            do d = 1, nd
              if (box%periodic) then
                cc(d) = wrap_cell(cc(d), nc(d))
              else
                cc(d) = min(max(cc(d), 0), nc(d) - 1)
              end if
            end do
            c = cell_index(cc, nc)
            if (box_lo(1, c) > box_hi(1, c)) cycle
            rel2 = 0.0_dp
            do d = 1, nd
              rel2 = rel2 + max(abs(dvec(d, i) - box_lo(d, c)), abs(dvec(d, i) - box_hi(d, c)))**2
            end do
            far = max(far, rel2)
          end do
        end do
      end do
      close(i) = min(sqrt(far), disp(i) + dmax)
    end do
  end subroutine local_displacements

  !> Time bins: the indices (ascending) of the listed pairs with at least one active member,
  !> found from the active particles' own rows, so that the cost follows the active
  !> particles, not the list.  Ascending order makes a pass over them sum in the very order
  !> of a pass over the whole list that skips the inactive pairs.  Where the active rows
  !> hold more than half the list, one scan of the list is cheaper than the sort.
  !> `key` (the caller's count of steps): the subset of the last call with the same key and
  !> an unchanged list is returned as it was.
  subroutine active_pairs(pairs, active, sub, nsub, key)
    type(pairs_t), intent(inout) :: pairs
    logical, intent(in) :: active(:)
    integer, allocatable, intent(inout) :: sub(:)
    integer, intent(out) :: nsub
    integer(i8), intent(in), optional :: key
    integer :: p, r, k, o, cap
    if (present(key)) then
      if (key == pairs%sub_key .and. pairs%sub_version == pairs%version .and. allocated(pairs%sub)) then
        nsub = pairs%nsub
        sub = pairs%sub(1:nsub)
        return
      end if
    end if
    if (.not. allocated(pairs%row_start)) then   ! (after a restart: no rows yet; Fortran's
      call index_rows(pairs, size(active))          !  .or. does not stop before size())
    else if (pairs%rows_version /= pairs%version .or. size(pairs%row_start) /= size(active) + 1) then
      call index_rows(pairs, size(active))
    end if
    cap = 0
    do p = 1, size(active)
      if (active(p)) cap = cap + pairs%row_start(p + 1) - pairs%row_start(p)
    end do
    if (allocated(sub)) then
      if (size(sub) < cap) deallocate(sub)
    end if
    if (.not. allocated(sub)) allocate(sub(max(16, cap)))
    nsub = 0
    if (2*cap > pairs%n) then
      do k = 1, pairs%n
        if (.not. (active(pairs%i(k)) .or. active(pairs%j(k)))) cycle
        nsub = nsub + 1
        sub(nsub) = k
      end do
    else
      do p = 1, size(active)
        if (.not. active(p)) cycle
        do r = pairs%row_start(p), pairs%row_start(p + 1) - 1
          k = pairs%row_pair(r)
          o = pairs%i(k) + pairs%j(k) - p
          if (active(o) .and. pairs%i(k) /= p) cycle   ! both active: once, from the lister's row
          nsub = nsub + 1
          sub(nsub) = k
        end do
      end do
      call radix_sort(sub(1:nsub), pairs%n)
    end if
    if (present(key)) then
      pairs%sub = sub(1:nsub)
      pairs%nsub = nsub
      pairs%sub_key = key
      pairs%sub_version = pairs%version
    end if
  end subroutine active_pairs

  !> CSR rows of the list: every pair k appears in the rows of both its particles.
  subroutine index_rows(pairs, n)
    type(pairs_t), intent(inout) :: pairs
    integer, intent(in) :: n
    integer :: k, p
    integer, allocatable :: fill(:)
    if (allocated(pairs%row_start)) deallocate(pairs%row_start)
    if (allocated(pairs%row_pair)) deallocate(pairs%row_pair)
    allocate(pairs%row_start(n + 1), pairs%row_pair(max(1, 2*pairs%n)), fill(n))
    pairs%row_start = 0
    do k = 1, pairs%n
      pairs%row_start(pairs%i(k) + 1) = pairs%row_start(pairs%i(k) + 1) + 1
      pairs%row_start(pairs%j(k) + 1) = pairs%row_start(pairs%j(k) + 1) + 1
    end do
    pairs%row_start(1) = 1
    do p = 1, n
      pairs%row_start(p + 1) = pairs%row_start(p + 1) + pairs%row_start(p)
    end do
    fill = pairs%row_start(1:n)
    do k = 1, pairs%n
      p = pairs%i(k)
      pairs%row_pair(fill(p)) = k
      fill(p) = fill(p) + 1
      p = pairs%j(k)
      pairs%row_pair(fill(p)) = k
      fill(p) = fill(p) + 1
    end do
    pairs%rows_version = pairs%version
  end subroutine index_rows

  !> Sort positive integers below kmax + 1 ascending: LSD radix sort, 11 bits a pass.
  subroutine radix_sort(a, kmax)
    integer, intent(inout) :: a(:)
    integer, intent(in) :: kmax
    integer, parameter :: bits = 11, nb = 2**bits
    integer :: cnt(0:nb), shift, i, d
    integer, allocatable :: b(:)
    if (size(a) < 2) return
    allocate(b(size(a)))
    shift = 0
    do while (shiftr(kmax, shift) > 0)
      cnt = 0
      do i = 1, size(a)
        d = iand(shiftr(a(i), shift), nb - 1)
        cnt(d + 1) = cnt(d + 1) + 1
      end do
      do d = 1, nb
        cnt(d) = cnt(d) + cnt(d - 1)
      end do
      do i = 1, size(a)               ! stable: equal digits keep their order
        d = iand(shiftr(a(i), shift), nb - 1)
        cnt(d) = cnt(d) + 1
        b(cnt(d)) = a(i)
      end do
      a = b
      shift = shift + bits
    end do
  end subroutine radix_sort

  !> Before rebuild_rows: a particle fails because it and the particles around it moved
  !> apart (close_i = max |delta_i - delta_j|).  Re-searched, its build position is taken
  !> in the frame of its neighbourhood, x - c (`shift` = c, the mean displacement of the
  !> passing particles in the cells of its ball cut_i + d_i + d_max; 0 with walls), so that
  !> the gas carried along with it stays at a small relative displacement; the particles
  !> there whose displacement differs from c by more than half its `margin` (how far
  !> close may reach once it is re-searched: r_build - cut, or 3 skin h_lo for ASPH) fail
  !> with it and are re-searched in the same frame.
  subroutine widen_failing(box, x, cut, margin, pairs, d2max, fail, shift)
    type(box_t), intent(in) :: box
    real(dp), intent(in) :: x(:, :), cut(:), margin(:), d2max
    type(pairs_t), intent(in) :: pairs
    logical, intent(inout) :: fail(:)
    real(dp), allocatable, intent(out) :: shift(:, :)
    integer :: n, nd, i, j, jj, d, c, a1, a2, a3, reach, ncell, cnt
    integer :: nc(max_dim), ci(max_dim), lo(max_dim), hi(max_dim), cc(max_dim)
    real(dp) :: cell(max_dim), dx(max_dim), side, ball, dmax, cf(max_dim)
    integer, allocatable :: cell_of(:), start(:), order(:), fill(:), pass_n(:), cells(:)
    real(dp), allocatable :: dvec(:, :), disp(:), pass_sum(:, :)
    logical, allocatable :: fail0(:)
    n = size(x, 2)
    nd = box%ndim
    allocate(shift(max_dim, n))
    shift = 0.0_dp
    if (n == 0 .or. .not. allocated(pairs%x_build)) return
    if (size(pairs%x_build, 2) /= n) return
    dmax = sqrt(d2max)
    side = max(pairs%median_build, (product(box%size(1:nd))/(8.0_dp*n))**(1.0_dp/nd))
    nc = 1
    cell = 1.0_dp
    do d = 1, nd
      nc(d) = max(1, min(int(box%size(d)/side), 100000))
      cell(d) = box%size(d)/nc(d)
    end do
    ncell = product(nc)
    allocate(cell_of(n), start(ncell + 1), order(n), fill(ncell), pass_n(ncell), pass_sum(max_dim, ncell), &
             dvec(max_dim, n), disp(n), cells(125))
    fail0 = fail
    start = 0
    pass_n = 0
    pass_sum = 0.0_dp
    dx = 0.0_dp
    do i = 1, n
      ci = 0
      do d = 1, nd
        ci(d) = min(max(int(pairs%x_build(d, i)/cell(d)), 0), nc(d) - 1)
      end do
      c = cell_index(ci, nc)
      cell_of(i) = c
      start(c + 1) = start(c + 1) + 1
      call image_of(box, x(:, i), pairs%x_build(:, i), dx)
      dvec(:, i) = dx
      disp(i) = sqrt(sum(dx(1:nd)**2))
      if (fail0(i)) cycle
      pass_n(c) = pass_n(c) + 1
      pass_sum(:, c) = pass_sum(:, c) + dx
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
    do i = 1, n
      if (.not. fail0(i)) cycle
      ball = cut(i) + disp(i) + dmax
      lo = 0
      hi = 0
      ci = 0
      do d = 1, nd
        reach = ceiling(ball/cell(d))
        ci(d) = min(max(int(pairs%x_build(d, i)/cell(d)), 0), nc(d) - 1)
        lo(d) = ci(d) - reach
        hi(d) = ci(d) + reach
      end do
      if (product(hi(1:nd) - lo(1:nd) + 1) > size(cells)) cycle   ! a wide ball: the full build's case
      cnt = 0
      cf = 0.0_dp
      c = 0
      do a3 = lo(3), hi(3)
        do a2 = lo(2), hi(2)
          do a1 = lo(1), hi(1)
            cc = [a1, a2, a3]
            do d = 1, nd
              if (box%periodic) then
                cc(d) = modulo(cc(d), nc(d))
              else
                cc(d) = min(max(cc(d), 0), nc(d) - 1)
              end if
            end do
            c = c + 1
            cells(c) = cell_index(cc, nc)
            cnt = cnt + pass_n(cells(c))
            cf = cf + pass_sum(:, cells(c))
          end do
        end do
      end do
      if (cnt > 0 .and. box%periodic) then
        cf = cf/cnt
      else
        cf = 0.0_dp
      end if
      shift(:, i) = cf
      do a1 = 1, c                   ! (a cell listed twice is harmless)
        do jj = start(cells(a1)), start(cells(a1) + 1) - 1
          j = order(jj)
          if (fail0(j)) cycle
          if (sqrt(sum((dvec(1:nd, j) - cf(1:nd))**2)) > 0.5_dp*margin(i)) then
            fail(j) = .true.
            shift(:, j) = cf
          end if
        end do
      end do
    end do
  end subroutine widen_failing

  !> The list is used once more without a rebuild.
  subroutine count_reuse(pairs)
    type(pairs_t), intent(inout) :: pairs
    pairs%reuses = pairs%reuses + 1
    pairs%total_reuses = pairs%total_reuses + 1
  end subroutine count_reuse

  !> With `metric` (ASPH) a pair is listed when |G_i x_ij| < eta_cut or |G_j x_ij| < eta_cut
  !> (either ellipsoid, |G x|^2 = x^T M x) and `radius` only sizes the cells; particle i
  !> scans the box of half-widths eta_cut sqrt((M_i^-1)_dd) around it (§3.1).
  !> With `n_owned` (slab decomposition) particles n_owned+1.. are another rank's halo: their
  !> pairs with this rank's particles are listed, pairs between two of them are not.
  subroutine build_pairs(box, x, radius, i_lo, i_hi, pairs, ierr, metric, eta_cut, n_owned)
    type(box_t), intent(in) :: box
    real(dp), intent(in) :: x(:, :)        !< positions (ndim, n)
    real(dp), intent(in) :: radius(:)      !< search radius of each particle
    integer, intent(in) :: i_lo, i_hi      !< particles whose pairs this rank lists
    type(pairs_t), intent(inout) :: pairs
    integer, intent(out) :: ierr
    real(dp), intent(in), optional :: metric(:, :, :)  !< ASPH metrics (ndim, ndim, n)
    real(dp), intent(in), optional :: eta_cut          !< the ellipsoids' size in eta space
    integer, intent(in), optional :: n_owned           !< particles beyond it are halo copies

    integer :: n, ndim, d, i, j, k, c, ncell, a1, a2, a3, jj, reach, nown, lo1, hi1
    integer :: nc(max_dim), ci(max_dim), lo(max_dim), hi(max_dim), cc(max_dim)
    real(dp) :: rmax, rmin, side, cell(max_dim), dx(max_dim), r2, ri2, frac(max_dim), gap2(3)
    logical :: whole(max_dim), ellip
    integer, allocatable :: cell_of(:), start(:), order(:), fill(:)
    real(dp), allocatable :: ext(:, :), xs(:, :)
    real(dp) :: minv(max_dim, max_dim), cut2, q2i, q2j, mi(max_dim, max_dim), half(max_dim)
    logical :: ok
    character(len=200) :: text

    ierr = 0
    n = size(x, 2)
    ndim = box%ndim
    nown = n
    if (present(n_owned)) nown = n_owned
    ellip = present(metric) .and. present(eta_cut)
    if (.not. allocated(pairs%i)) allocate(pairs%i(max(16, 8*n)), pairs%j(max(16, 8*n)))
    if (n == 0) then                ! a rank whose slab holds no particles
      pairs%n = 0
      pairs%candidates = 0
      call record_build(pairs, x, radius, ellip, metric, eta_cut)
      pairs%e_build = radius
      return
    end if
    allocate(ext(ndim, n))
    if (ellip) then                 ! half-widths of each ellipsoid's bounding box
      cut2 = eta_cut*eta_cut
      do i = 1, n
        call inverse(ndim, metric(:, :, i), minv(1:ndim, 1:ndim), ok, 0.0_dp)
        do d = 1, ndim
          ext(d, i) = eta_cut*sqrt(max(minv(d, d), 0.0_dp))
        end do
      end do
    else
      do d = 1, ndim
        ext(d, :) = radius
      end do
    end if
    rmax = maxval(radius)
    rmin = minval(radius)
    if (.not. (rmin > 0.0_dp) .or. .not. (rmax < huge(1.0_dp))) then
      call raise_error(ERR_STATE, 'neighbour search: search radius is not positive and finite', ierr)
      return
    end if
    do d = 1, ndim
      if (box%periodic .and. maxval(ext(d, :)) >= 0.5_dp*box%size(d)) then
        write(text, '(a,es10.3,a,i0,a,es10.3,a)') 'the kernel radius 3h = ', maxval(ext(d, :)), &
          ' reaches half the periodic box along axis ', d, ' (size ', box%size(d), &
          '): too few particles for the kernel'
        call raise_error(ERR_INPUT, trim(text), ierr)
        return
      end if
    end do
    ! Cells of half the median radius: a particle scans the cells within its own radius,
    ! skipping those wholly beyond it, so both the common and the rare large radii are
    ! cheap (3D Sod: 6x fewer distance tests than cells of the smallest radius); never
    ! more than about 2 cells per particle.
    side = max(0.5_dp*percentile_radius(radius, 0.5_dp), (product(box%size(1:ndim))/(2.0_dp*n))**(1.0_dp/ndim))
    nc = 1
    cell = 1.0_dp
    do d = 1, ndim
      nc(d) = max(1, min(int(box%size(d)/side), 1000000))
      cell(d) = box%size(d)/nc(d)
    end do
    ncell = product(nc)

    ! Counting sort of the particles into cells.
    allocate(cell_of(n), start(ncell + 1), order(n), fill(ncell))
    start = 0
    do i = 1, n
      ci = 0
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
    allocate(xs(ndim, n))
    do jj = 1, n
      xs(:, jj) = x(1:ndim, order(jj))
    end do
    half = huge(1.0_dp)
    if (box%periodic) half = 0.5_dp*box%size

    ! Particle i scans the cells within its own radius and lists j when r < r_i and
    ! either j cannot see i (r >= r_j) or both see each other and i < j: every pair with
    ! r < max(r_i, r_j) is listed exactly once, by the owner of the larger radius.
    pairs%n = 0
    pairs%candidates = 0
    do i = i_lo, i_hi
      ri2 = radius(i)*radius(i)
      if (ellip) mi(1:ndim, 1:ndim) = metric(:, :, i)
      do d = 1, max_dim
        lo(d) = 0
        hi(d) = 0
        ci(d) = 0
        frac(d) = 0.0_dp
        whole(d) = .true.
        if (d > ndim) cycle
        ci(d) = min(max(int(x(d, i)/cell(d)), 0), nc(d) - 1)
        frac(d) = x(d, i) - ci(d)*cell(d)
        reach = ceiling(ext(d, i)/cell(d))
        whole(d) = box%periodic .and. 2*reach + 1 >= nc(d)
        if (whole(d)) then
          lo(d) = 0                      ! the whole axis, each cell once
          hi(d) = nc(d) - 1
        else
          lo(d) = ci(d) - reach
          hi(d) = ci(d) + reach
          if (.not. box%periodic) then
            lo(d) = max(lo(d), 0)
            hi(d) = min(hi(d), nc(d) - 1)
          end if
        end if
      end do
      ! cells wholly farther than r_i are skipped (gap2: squared distance to the cell)
      ! (ellipsoids: cells beyond the bounding box along any axis are skipped)
      do a3 = lo(3), hi(3)
        gap2(3) = axis_gap2(a3 - ci(3), frac(3), cell(3), whole(3))
        if (ellip) then
          if (ndim == 3) then
            if (gap2(3) >= ext(3, i)**2) cycle
          end if
          gap2(3) = 0.0_dp
        end if
        if (gap2(3) >= ri2) cycle
        do a2 = lo(2), hi(2)
          gap2(2) = gap2(3) + axis_gap2(a2 - ci(2), frac(2), cell(2), whole(2))
          if (ellip) then
            if (ndim >= 2) then
              if (gap2(2) >= ext(2, i)**2) cycle
            end if
            gap2(2) = 0.0_dp
          end if
          if (gap2(2) >= ri2) cycle
          lo1 = lo(1)
          hi1 = hi(1)
          if (ellip .and. ndim == 2 .and. .not. (whole(1) .or. whole(2))) then
            ! a tilted, elongated ellipse covers a small part of its bounding box: scan in
            ! this row of cells only the cells its x-extent over the row's y-range reaches
            call ellipse_row_cells(mi, cut2, ext(:, i), (a2 - ci(2))*cell(2) - frac(2), cell(2), frac(1), &
                                   cell(1), lo1, hi1)
            lo1 = max(lo(1), ci(1) + lo1)
            hi1 = min(hi(1), ci(1) + hi1)
          end if
          do a1 = lo1, hi1
            gap2(1) = gap2(2) + axis_gap2(a1 - ci(1), frac(1), cell(1), whole(1))
            if (ellip) then
              if (gap2(1) >= ext(1, i)**2) cycle
              gap2(1) = 0.0_dp
            end if
            if (gap2(1) >= ri2) cycle
            cc = [modulo(a1, nc(1)), modulo(a2, nc(2)), modulo(a3, nc(3))]
            c = cell_index(cc, nc)
            do jj = start(c), start(c + 1) - 1
              j = order(jj)
              if (j == i) cycle
              if (i > nown .and. j > nown) cycle             ! two halo copies: not ours
              pairs%candidates = pairs%candidates + 1
              ! the separation (asph_box's min_image, bit for bit), from the positions in
              ! cell order (contiguous within a cell); written out so that it inlines
              do k = 1, ndim
                dx(k) = x(k, i) - xs(k, jj)
                if (abs(dx(k)) >= half(k)) dx(k) = dx(k) - box%size(k)*anint(dx(k)/box%size(k))
              end do
              if (ellip) then       ! x^T M x (asph_matrix's sym_quadratic, written out in 2D)
                if (ndim == 2) then
                  q2i = mi(1, 1)*dx(1)*dx(1) + 2.0_dp*mi(1, 2)*dx(1)*dx(2) + mi(2, 2)*dx(2)*dx(2)
                  if (q2i >= cut2) cycle
                  q2j = metric(1, 1, j)*dx(1)*dx(1) + 2.0_dp*metric(1, 2, j)*dx(1)*dx(2) + &
                        metric(2, 2, j)*dx(2)*dx(2)
                else
                  q2i = sym_quadratic(ndim, mi, dx)
                  if (q2i >= cut2) cycle
                  q2j = sym_quadratic(ndim, metric(:, :, j), dx)
                end if
                if (q2j < cut2 .and. j < i) cycle               ! j lists it
              else
                r2 = 0.0_dp
                do k = 1, ndim
                  r2 = r2 + dx(k)*dx(k)
                end do
                if (r2 >= ri2) cycle
                if (r2 < radius(j)*radius(j) .and. j < i) cycle   ! j lists it
              end if
              call push(pairs, i, j)
            end do
          end do
        end do
      end do
    end do
    call record_build(pairs, x, radius, ellip, metric, eta_cut)
    pairs%e_build = maxval(ext, dim=1)
  end subroutine build_pairs

  !> Time bins, one rank (no halo): re-search only the particles whose own completeness
  !> test failed (`fail`, from pairs_still_complete).  Each keeps its build state per
  !> particle: a failing particle f takes its present position, radius (and metric) as its
  !> new build state, its old pairs are dropped, and it lists every j whose *build* state
  !> puts the pair inside either build kernel, the very rule of build_pairs applied to the
  !> stored build states.  So the test's invariant (an unlisted pair lies outside both
  !> build kernels, measured between the build positions) holds for every pair, and the
  !> test stays sound for all particles.  `done` is .false. (nothing changed) where a kernel
  !> reaches half the periodic box: the caller rebuilds in full, which reports it.
  !> `shift` (widen_failing): a re-searched particle's build position is x - shift.
  subroutine rebuild_rows(box, x, radius, pairs, fail, shift, done, metric, eta_cut)
    type(box_t), intent(in) :: box
    real(dp), intent(in) :: x(:, :), radius(:), shift(:, :)
    type(pairs_t), intent(inout) :: pairs
    logical, intent(in) :: fail(:)
    logical, intent(out) :: done
    real(dp), intent(in), optional :: metric(:, :, :), eta_cut
    integer :: n, nd, d, f, j, k, m, c, ncell, a1, a2, a3, jj
    integer :: nc(max_dim), ci(max_dim), lo(max_dim), hi(max_dim), cc(max_dim), reach(max_dim)
    real(dp) :: side, cell(max_dim), frac(max_dim), dx(max_dim), gap(max_dim), e_all, e_c, r2, cut2
    real(dp) :: minv(max_dim, max_dim)
    logical :: ellip, ok, whole(max_dim), far
    integer, allocatable :: cell_of(:), start(:), order(:), fill(:)
    real(dp), allocatable :: cell_e(:)
    n = size(x, 2)
    nd = box%ndim
    ellip = present(metric) .and. present(eta_cut)
    done = .false.
    ! no half-widths of the build (a checkpoint written before they were kept): the full build
    if (.not. allocated(pairs%e_build)) return
    if (size(pairs%e_build) /= n) return
    if (ellip) cut2 = eta_cut*eta_cut
    ! the failing particles' new build kernels (their half-widths first: a kernel reaching
    ! half the periodic box leaves the error to the full build)
    do f = 1, n
      if (.not. fail(f)) cycle
      if (ellip) then
        call inverse(nd, metric(:, :, f), minv(1:nd, 1:nd), ok, 0.0_dp)
        e_c = 0.0_dp
        do d = 1, nd
          e_c = max(e_c, eta_cut*sqrt(max(minv(d, d), 0.0_dp)))
        end do
      else
        e_c = radius(f)
      end if
      if (box%periodic .and. e_c >= 0.5_dp*minval(box%size(1:nd))) return
      if (.not. (radius(f) > 0.0_dp .and. radius(f) < huge(1.0_dp))) return
    end do
    do f = 1, n
      if (.not. fail(f)) cycle
      do d = 1, nd
        pairs%x_build(d, f) = x(d, f) - shift(d, f)
        if (box%periodic) then         ! into [0, L), as wrap_or_reflect does
          pairs%x_build(d, f) = modulo(pairs%x_build(d, f), box%size(d))
          if (pairs%x_build(d, f) >= box%size(d)) pairs%x_build(d, f) = 0.0_dp
        end if
      end do
      pairs%r_build(f) = radius(f)
      if (ellip) then
        pairs%m_build(:, :, f) = metric(:, :, f)
        call inverse(nd, metric(:, :, f), minv(1:nd, 1:nd), ok, 0.0_dp)
        pairs%e_build(f) = 0.0_dp
        do d = 1, nd
          pairs%e_build(f) = max(pairs%e_build(f), eta_cut*sqrt(max(minv(d, d), 0.0_dp)))
        end do
      else
        pairs%e_build(f) = radius(f)
      end if
    end do
    done = .true.
    m = 0                             ! drop the failing particles' pairs, the others in order
    do k = 1, pairs%n
      if (fail(pairs%i(k)) .or. fail(pairs%j(k))) cycle
      m = m + 1
      pairs%i(m) = pairs%i(k)
      pairs%j(m) = pairs%j(k)
    end do
    pairs%n = m
    ! cells on the build positions (as build_pairs sizes them), each with its largest kernel
    side = max(0.5_dp*pairs%median_build, (product(box%size(1:nd))/(2.0_dp*n))**(1.0_dp/nd))
    nc = 1
    cell = 1.0_dp
    do d = 1, nd
      nc(d) = max(1, min(int(box%size(d)/side), 1000000))
      cell(d) = box%size(d)/nc(d)
    end do
    ncell = product(nc)
    allocate(cell_of(n), start(ncell + 1), order(n), fill(ncell), cell_e(ncell))
    start = 0
    cell_e = 0.0_dp
    do j = 1, n
      ci = 0
      do d = 1, nd
        ci(d) = min(max(int(pairs%x_build(d, j)/cell(d)), 0), nc(d) - 1)
      end do
      cell_of(j) = cell_index(ci, nc)
      start(cell_of(j) + 1) = start(cell_of(j) + 1) + 1
      cell_e(cell_of(j)) = max(cell_e(cell_of(j)), pairs%e_build(j))
    end do
    start(1) = 1
    do c = 1, ncell
      start(c + 1) = start(c) + start(c + 1)
    end do
    fill = 0
    do j = 1, n
      c = cell_of(j)
      order(start(c) + fill(c)) = j
      fill(c) = fill(c) + 1
    end do
    e_all = maxval(pairs%e_build)
    dx = 0.0_dp
    do f = 1, n
      if (.not. fail(f)) cycle
      pairs%rows_rebuilt = pairs%rows_rebuilt + 1
      do d = 1, max_dim            ! the cells that any kernel reaching f can lie in
        lo(d) = 0
        hi(d) = 0
        ci(d) = 0
        frac(d) = 0.0_dp
        whole(d) = .true.
        if (d > nd) cycle
        ci(d) = min(max(int(pairs%x_build(d, f)/cell(d)), 0), nc(d) - 1)
        frac(d) = pairs%x_build(d, f) - ci(d)*cell(d)
        reach(d) = ceiling(max(pairs%e_build(f), e_all)/cell(d))
        whole(d) = box%periodic .and. 2*reach(d) + 1 >= nc(d)
        if (whole(d)) then
          hi(d) = nc(d) - 1
        else
          lo(d) = ci(d) - reach(d)
          hi(d) = ci(d) + reach(d)
          if (.not. box%periodic) then
            lo(d) = max(lo(d), 0)
            hi(d) = min(hi(d), nc(d) - 1)
          end if
        end if
      end do
      do a3 = lo(3), hi(3)
        gap(3) = sqrt(axis_gap2(a3 - ci(3), frac(3), cell(3), whole(3)))
        do a2 = lo(2), hi(2)
          gap(2) = sqrt(axis_gap2(a2 - ci(2), frac(2), cell(2), whole(2)))
          do a1 = lo(1), hi(1)
            gap(1) = sqrt(axis_gap2(a1 - ci(1), frac(1), cell(1), whole(1)))
            cc = [modulo(a1, nc(1)), modulo(a2, nc(2)), modulo(a3, nc(3))]
            c = cell_index(cc, nc)
            ! a kernel holds points within its half-width along every axis
            e_c = max(pairs%e_build(f), cell_e(c))
            if (any(gap(1:nd) >= e_c)) cycle
            do jj = start(c), start(c + 1) - 1
              j = order(jj)
              if (j == f) cycle
              if (fail(j) .and. j < f) cycle          ! both re-searched: listed from j
              ! the minimum image (inline: this is the hot loop), and a prefilter: neither kernel holds a point beyond its half-width (with a
              ! margin of 1e-9 for the round-off of the half-width, so it never drops a pair)
              e_c = (1.0_dp + 1.0e-9_dp)*max(pairs%e_build(f), pairs%e_build(j))
              call image_of(box, pairs%x_build(:, f), pairs%x_build(:, j), dx)
              far = .false.
              do d = 1, nd
                if (abs(dx(d)) >= e_c) far = .true.
              end do
              if (far) cycle
              if (ellip) then
                if (sym_quadratic(nd, pairs%m_build(:, :, f), dx) >= cut2 .and. &
                    sym_quadratic(nd, pairs%m_build(:, :, j), dx) >= cut2) cycle
              else
                r2 = sum(dx(1:nd)**2)
                if (r2 >= max(pairs%r_build(f), pairs%r_build(j))**2) cycle
              end if
              call push(pairs, f, j)
            end do
          end do
        end do
      end do
    end do
    pairs%partial = pairs%partial + 1
    pairs%version = pairs%version + 1
  end subroutine rebuild_rows

  !> What the reuse test needs to know about the build.
  subroutine record_build(pairs, x, radius, ellip, metric, eta_cut)
    type(pairs_t), intent(inout) :: pairs
    real(dp), intent(in) :: x(:, :), radius(:)
    logical, intent(in) :: ellip
    real(dp), intent(in), optional :: metric(:, :, :), eta_cut
    pairs%builds = pairs%builds + 1
    pairs%version = pairs%version + 1
    pairs%reuses = 0
    pairs%x_build = x
    pairs%r_build = radius
    pairs%median_build = 0.0_dp
    if (size(radius) > 0) pairs%median_build = percentile_radius(radius, 0.5_dp)
    if (ellip) then
      pairs%m_build = metric
      pairs%eta_build = eta_cut
    else if (allocated(pairs%m_build)) then
      deallocate(pairs%m_build)
    end if
  end subroutine record_build

  !> 2D: the cell offsets o_lo ... o_hi along x (relative to the particle's cell, in which it
  !> sits at `frac_x`) that the ellipse x^T M x < cut2 around it reaches within the row of
  !> cells spanning [y0, y0 + cell_y) relative to it.  The ellipse's right edge x_r(y) is
  !> concave, so its largest value over the row is at the row's point nearest the y of the
  !> rightmost point (-M12/M22 ext_x); likewise the left edge.  Widened by 1e-6 ext_x, far
  !> beyond the rounding of the square root near the ellipse's top (~1e-8 ext_x): the
  !> candidates' own test decides, and no cell that holds one of its pairs is dropped.
  pure subroutine ellipse_row_cells(m, cut2, ext, y0, cell_y, frac_x, cell_x, o_lo, o_hi)
    real(dp), intent(in) :: m(max_dim, max_dim), cut2, ext(:), y0, cell_y, frac_x, cell_x
    integer, intent(out) :: o_lo, o_hi
    real(dp) :: ylo, yhi, y, xl, xr, margin
    ylo = max(y0, -ext(2))
    yhi = min(y0 + cell_y, ext(2))
    margin = 1e-6_dp*ext(1)
    y = min(max(-m(1, 2)/m(2, 2)*ext(1), ylo), yhi)
    xr = (-m(1, 2)*y + sqrt(max(0.0_dp, m(1, 2)**2*y*y - m(1, 1)*(m(2, 2)*y*y - cut2))))/m(1, 1) + margin
    y = min(max(m(1, 2)/m(2, 2)*ext(1), ylo), yhi)
    xl = (-m(1, 2)*y - sqrt(max(0.0_dp, m(1, 2)**2*y*y - m(1, 1)*(m(2, 2)*y*y - cut2))))/m(1, 1) - margin
    xr = min(xr, ext(1) + margin)
    xl = max(xl, -ext(1) - margin)
    o_lo = floor((frac_x + xl)/cell_x)
    o_hi = floor((frac_x + xr)/cell_x)
  end subroutine ellipse_row_cells

  !> Squared distance along one axis from a point (at `frac` inside its cell) to the cell
  !> `o` cells away; 0 when the axis is scanned whole (offsets are then not distances).
  real(dp) pure function axis_gap2(o, frac, cell, whole) result(g2)
    integer, intent(in) :: o
    real(dp), intent(in) :: frac, cell
    logical, intent(in) :: whole
    real(dp) :: g
    g = 0.0_dp
    if (.not. whole) then
      if (o > 0) then
        g = o*cell - frac
      else if (o < 0) then
        g = frac - (o + 1)*cell
      end if
    end if
    g2 = g*g
  end function axis_gap2

  !> The q-quantile of the radii: the k-th smallest of a sample of at most 4096, found
  !> by quickselect (the same value a full sort gives, in O(n) instead of O(n^2)).
  real(dp) function percentile_radius(radius, q) result(r)
    real(dp), intent(in) :: radius(:), q
    real(dp), allocatable :: a(:)
    integer :: n, stride, k, lo, hi, i, j
    real(dp) :: pivot, t
    n = size(radius)
    stride = max(1, n/4096)
    a = radius(1:n:stride)
    k = max(1, min(size(a), nint(q*size(a))))
    lo = 1
    hi = size(a)
    do while (lo < hi)               ! Hoare partition around the middle element
      pivot = a((lo + hi)/2)
      i = lo
      j = hi
      do while (i <= j)
        do while (a(i) < pivot)
          i = i + 1
        end do
        do while (a(j) > pivot)
          j = j - 1
        end do
        if (i <= j) then
          t = a(i)
          a(i) = a(j)
          a(j) = t
          i = i + 1
          j = j - 1
        end if
      end do
      if (k <= j) then
        hi = j
      else if (k >= i) then
        lo = i
      else
        exit                         ! a(j+1:i-1) all equal the pivot
      end if
    end do
    r = a(k)
  end function percentile_radius

  real(dp) function largest_eigenvalue(n, a) result(lmax)
    use asph_matrix, only: sym_eigen
    integer, intent(in) :: n
    real(dp), intent(in) :: a(n, n)
    real(dp) :: lam(n), vec(n, n)
    call sym_eigen(n, 0.5_dp*(a + transpose(a)), lam, vec)
    lmax = lam(n)
  end function largest_eigenvalue


  !> Cell c of a periodic row of n cells, for c within one row of it (-n <= c < 2n: the test's
  !> windows span fewer than n cells); modulo's answer without its division (a hot loop).
  integer pure function wrap_cell(c, n) result(w)
    integer, intent(in) :: c, n
    w = c
    if (w < 0) then
      w = w + n
    else if (w >= n) then
      w = w - n
    end if
  end function wrap_cell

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
