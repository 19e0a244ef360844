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
  use asph_kinds, only: dp, max_dim, msg_len
  use asph_box, only: box_t, min_image
  use asph_errors, only: ERR_INPUT, ERR_STATE, raise_error
  use asph_matrix, only: inverse, sym_quadratic
  implicit none
  private
  public :: pairs_t, neighbour_params_t, read_neighbours_nml, write_neighbours_nml, &
            build_pairs, pairs_still_complete, max_displacement2, count_reuse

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
    do i = 1, size(x, 2)
      call min_image(box, x(:, i), pairs%x_build(:, i), dx)
      d2max = max(d2max, sum(dx(1:box%ndim)**2))
    end do
  end function max_displacement2

  !> May the list be used for kernel radii `cut` at positions x, given the largest squared
  !> displacement d2max of any particle (on any rank) since the build?  No side effects:
  !> the caller counts the reuse (count_reuse) once every rank agrees.
  !> ASPH (`gmap`, `h_lo` given, list built with metrics): a pair left out had
  !> |G_k,b x_b| >= eta_b for both particles k at the build; now |G_k x| >= eta_b / c_k
  !> - 2 d_max / h_lo,k with c_k = |G_k,b G_k^-1| (the shape change), which must stay
  !> >= eta_max = 3 for every particle.
  !> `local` (time bins): the closing of a pair is bounded by d_i + D_i instead of 2 d_max,
  !> D_i the largest displacement of the particles whose build positions lay within
  !> cut_i + d_i + d_max of particle i's (local_displacements): only those can have entered
  !> its kernel.  Near a strong shock the fast gas far from the smallest kernels no longer
  !> forces a rebuild.
  logical function pairs_still_complete(box, p, x, cut, pairs, d2max, gmap, h_lo, local) result(ok)
    type(box_t), intent(in) :: box
    type(neighbour_params_t), intent(in) :: p
    real(dp), intent(in) :: x(:, :), cut(:), d2max
    type(pairs_t), intent(in) :: pairs
    real(dp), intent(in), optional :: gmap(:, :, :), h_lo(:)
    logical, intent(in), optional :: local
    integer :: i, nd
    real(dp) :: hinv(max_dim, max_dim), a(max_dim, max_dim), c2
    real(dp), allocatable :: close(:)
    logical :: inv_ok
    ok = .false.
    if (.not. allocated(pairs%r_build)) return
    if (size(pairs%r_build) /= size(cut) .or. pairs%reuses >= p%max_reuse) return
    if (present(gmap) .neqv. allocated(pairs%m_build)) return
    if (size(pairs%x_build, 2) /= size(x, 2)) return
    allocate(close(size(cut)))
    close = 2.0_dp*sqrt(d2max)       ! how far an unlisted pair of i can have closed
    if (present(local)) then
      if (local) call local_displacements(box, x, cut, pairs, sqrt(d2max), close)
    end if
    if (present(gmap) .and. present(h_lo)) then
      nd = box%ndim
      ok = .true.
      do i = 1, size(cut)
        if (nd == 1) then            ! c^2 = M_b / M
          inv_ok = .true.
          c2 = pairs%m_build(1, 1, i)/(gmap(1, 1, i)*gmap(1, 1, i))
        else
          call inverse(nd, gmap(:, :, i), hinv(1:nd, 1:nd), inv_ok, 0.0_dp)
          a(1:nd, 1:nd) = matmul(hinv(1:nd, 1:nd), matmul(pairs%m_build(:, :, i), hinv(1:nd, 1:nd)))
          c2 = largest_eigenvalue(nd, a(1:nd, 1:nd))
        end if
        if (.not. inv_ok .or. pairs%eta_build/sqrt(c2) - close(i)/h_lo(i) < 3.0_dp) then
          ok = .false.
          exit
        end if
      end do
    else
      ok = all(cut + close <= pairs%r_build)
    end if
  end function pairs_still_complete

  !> close(i) = d_i + D_i: d_i particle i's displacement since the build, D_i the largest
  !> displacement of the particles built within cut_i + d_i + d_max of it (a grid of cells
  !> on the build positions holds each cell's largest displacement).  Where that ball spans
  !> more than 5 cells per axis, or reaches beyond the largest build radius (under MPI the
  !> halo is complete only that far), D_i = d_max.
  subroutine local_displacements(box, x, cut, pairs, dmax, close)
    type(box_t), intent(in) :: box
    real(dp), intent(in) :: x(:, :), cut(:), dmax
    type(pairs_t), intent(in) :: pairs
    real(dp), intent(inout) :: close(:)
    integer :: n, nd, i, d, c, a1, a2, a3, reach
    integer :: nc(max_dim), ci(max_dim), lo(max_dim), hi(max_dim), cc(max_dim)
    real(dp) :: cell(max_dim), dx(max_dim), side, ball, r_max, dloc
    real(dp), allocatable :: disp(:), cell_max(:)
    integer, allocatable :: cell_of(:)
    logical :: fallback
    n = size(x, 2)
    nd = box%ndim
    if (n == 0) return
    allocate(disp(n), cell_of(n))
    dx = 0.0_dp
    do i = 1, n
      call min_image(box, x(:, i), pairs%x_build(:, i), dx)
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
    allocate(cell_max(product(nc)))
    cell_max = 0.0_dp
    do i = 1, n
      ci = 0
      do d = 1, nd
        ci(d) = min(max(int(pairs%x_build(d, i)/cell(d)), 0), nc(d) - 1)
      end do
      cell_of(i) = cell_index(ci, nc)
      cell_max(cell_of(i)) = max(cell_max(cell_of(i)), disp(i))
    end do
    do i = 1, n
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
      dloc = 0.0_dp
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
            c = cell_index(cc, nc)
            dloc = max(dloc, cell_max(c))
          end do
        end do
      end do
      close(i) = disp(i) + dloc
    end do
  end subroutine local_displacements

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

    integer :: n, ndim, d, i, j, k, c, ncell, a1, a2, a3, jj, reach, nown
    integer :: nc(max_dim), ci(max_dim), lo(max_dim), hi(max_dim), cc(max_dim)
    real(dp) :: rmax, rmin, side, cell(max_dim), dx(max_dim), r2, ri2, frac(max_dim), gap2(3)
    logical :: whole(max_dim), ellip
    integer, allocatable :: cell_of(:), start(:), order(:), fill(:)
    real(dp), allocatable :: ext(:, :)
    real(dp) :: minv(max_dim, max_dim), cut2, q2i, q2j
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

    ! Particle i scans the cells within its own radius and lists j when r < r_i and
    ! either j cannot see i (r >= r_j) or both see each other and i < j: every pair with
    ! r < max(r_i, r_j) is listed exactly once, by the owner of the larger radius.
    pairs%n = 0
    pairs%candidates = 0
    do i = i_lo, i_hi
      ri2 = radius(i)*radius(i)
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
          do a1 = lo(1), hi(1)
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
              call min_image(box, x(:, i), x(:, j), dx)
              r2 = 0.0_dp
              do k = 1, ndim
                r2 = r2 + dx(k)*dx(k)
              end do
              if (ellip) then
                q2i = sym_quadratic(ndim, metric(:, :, i), dx)
                if (q2i >= cut2) cycle
                q2j = sym_quadratic(ndim, metric(:, :, j), dx)
                if (q2j < cut2 .and. j < i) cycle               ! j lists it
              else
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
  end subroutine build_pairs

  !> What the reuse test needs to know about the build.
  subroutine record_build(pairs, x, radius, ellip, metric, eta_cut)
    type(pairs_t), intent(inout) :: pairs
    real(dp), intent(in) :: x(:, :), radius(:)
    logical, intent(in) :: ellip
    real(dp), intent(in), optional :: metric(:, :, :), eta_cut
    pairs%builds = pairs%builds + 1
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

  !> The q-quantile of the radii (by a partial sort of a sample of at most 4096).
  real(dp) function percentile_radius(radius, q) result(r)
    real(dp), intent(in) :: radius(:), q
    real(dp), allocatable :: sample(:)
    integer :: n, stride, k, i, j
    real(dp) :: t
    n = size(radius)
    stride = max(1, n/4096)
    sample = radius(1:n:stride)
    k = size(sample)
    do i = 2, k                      ! insertion sort of the sample
      t = sample(i)
      j = i - 1
      do while (j >= 1)
        if (sample(j) <= t) exit
        sample(j + 1) = sample(j)
        j = j - 1
      end do
      sample(j + 1) = t
    end do
    r = sample(max(1, min(k, nint(q*k))))
  end function percentile_radius

  real(dp) function largest_eigenvalue(n, a) result(lmax)
    use asph_matrix, only: sym_eigen
    integer, intent(in) :: n
    real(dp), intent(in) :: a(n, n)
    real(dp) :: lam(n), vec(n, n)
    call sym_eigen(n, 0.5_dp*(a + transpose(a)), lam, vec)
    lmax = lam(n)
  end function largest_eigenvalue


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
