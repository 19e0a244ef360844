!> PM mass assignment and force interpolation (PHYSICS.md §9.1): the CIC and TSC clouds,
!> the same weights both ways (so momentum is conserved), on this rank's slab planes.
!> Called by asph_pm (deposit, interpolate) and asph_pm_slabs (the cell of a position).
module asph_pm_clouds
  use mpi_f08, only: MPI_Wtime
  use asph_kinds, only: dp, i8
  use asph_pm_mesh
  implicit none
  private
  public :: cell_of, cell_of_tsc, deposit, interpolate

contains

  !> Cell of a coordinate: s = x/Delta (as x (1/Delta)), i0 = floor(s) mod N (0-based),
  !> f = s - floor(s).  The single definition used by the routing and by both CIC kernels
  !> (they must agree).  Small enough to be inlined; the rare periodic wrap is out of line.
  pure subroutine cell_of(pm, xd, i0, f)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: xd
    integer, intent(out) :: i0
    real(dp), intent(out) :: f
    real(dp) :: s, fl
    s = xd*pm%inv_delta
    if (s >= 0.0_dp .and. s < pm%rn) then  ! inside the box: floor = truncation
      i0 = int(s)
      f = s - real(i0, dp)
    else
      fl = aint(s)
      if (fl > s) fl = fl - 1.0_dp        ! floor in real arithmetic (no integer overflow)
      f = s - fl
      call wrap_cell(pm, fl, i0)
    end if
  end subroutine cell_of

  !> Outside [0, L): the periodic image of cell fl (|x| <= 1e12 L).
  pure subroutine wrap_cell(pm, fl, i0)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: fl
    integer, intent(out) :: i0
    i0 = int(modulo(fl, pm%rn))
    if (i0 >= pm%n .or. i0 < 0) i0 = 0    ! guard against modulo rounding
  end subroutine wrap_cell

  !> cell_of for the particles p0 .. p0+nb-1 of x, dimension by dimension: the same
  !> numbers, in a loop the compiler can vectorise (the rare wrap is redone by cell_of).
  subroutine block_cells(pm, x, p0, nb, ic, fc)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :)
    integer, intent(in) :: p0, nb
    integer, intent(out) :: ic(blk, 3)
    real(dp), intent(out) :: fc(blk, 3)
    real(dp) :: s, top, rn, inv, smin, smax
    integer :: d, q
    rn = pm%rn
    inv = pm%inv_delta
    top = rn - 0.5_dp               ! clamp for the conversion only: in range, int(s) = floor(s)
    do d = 1, pm%ndim
      smin = 0.0_dp                 ! min/max reductions (not a logical or): the loop vectorises
      smax = 0.0_dp
      do q = 1, nb
        s = x(d, p0 + q - 1)*inv
        smin = min(smin, s)
        smax = max(smax, s)
        ic(q, d) = int(min(max(s, 0.0_dp), top))
        fc(q, d) = s - real(ic(q, d), dp)
      end do
      if (smin < 0.0_dp .or. smax >= rn) then
        do q = 1, nb
          call cell_of(pm, x(d, p0 + q - 1), ic(q, d), fc(q, d))
        end do
      end if
    end do
  end subroutine block_cells

  !> CIC density rho~ = sum m w / Delta^ndim into this rank's planes (axis 3; all in 1D).
  !> keep: add to the mesh instead of starting from zero.
  subroutine deposit(pm, x, m, keep)
    type(pm_t), intent(inout) :: pm
    real(dp), intent(in) :: x(:, :), m(:)
    logical, intent(in), optional :: keep
    integer :: p, p0, q, nb, ic(blk, 3), i0, i1, n
    real(dp) :: fc(blk, 3), fx, wm, inv_vol, t0
    t0 = MPI_Wtime()
    pm%density_valid = .false.
    if (.not. present(keep)) then
      pm%r = 0.0_dp
    else if (.not. keep) then
      pm%r = 0.0_dp
    end if
    n = pm%n
    inv_vol = pm%inv_delta**pm%ndim
    if (pm%tsc) then
      call deposit_tsc(pm, x, m, inv_vol, pm%r)
      pm%seconds(PM_PH_ASSIGN) = pm%seconds(PM_PH_ASSIGN) + (MPI_Wtime() - t0)
      return
    end if
    associate (r => pm%r)
      select case (pm%ndim)
      case (1)
        do p0 = 1, size(m), blk
          nb = min(blk, size(m) - p0 + 1)
          call block_cells(pm, x, p0, nb, ic, fc)
          do q = 1, nb
            p = p0 + q - 1
            i0 = ic(q, 1)
            fx = fc(q, 1)
            i1 = i0 + 1
            if (i1 == n) i1 = 0
            wm = m(p)*inv_vol
            r(i0 + 1, 1, 1) = r(i0 + 1, 1, 1) + (1.0_dp - fx)*wm
            r(i1 + 1, 1, 1) = r(i1 + 1, 1, 1) + fx*wm
          end do
        end do
      case (2)
        call deposit_2d(pm, x, m, inv_vol, r)
      case default
        call deposit_3d(pm, x, m, inv_vol, r)
      end select
    end associate
    pm%seconds(PM_PH_ASSIGN) = pm%seconds(PM_PH_ASSIGN) + (MPI_Wtime() - t0)
  end subroutine deposit

  !> 2D CIC deposit, as deposit_3d (linear mesh r(0:), rows of n1pad).
  subroutine deposit_2d(pm, x, m, inv_vol, r)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :), m(:), inv_vol
    real(dp), intent(inout) :: r(0:*)
    integer :: p, p0, q, nb, ic(blk, 3), n, nloc, kl0, kl1, k1
    integer(i8) :: oi, ok, row
    real(dp) :: fc(blk, 3), fx, fz, gx, wm, wz
    n = pm%n
    nloc = pm%nloc
    row = pm%n1pad
    do p0 = 1, size(m), blk
      nb = min(blk, size(m) - p0 + 1)
      call block_cells(pm, x, p0, nb, ic, fc)
      do q = 1, nb
        p = p0 + q - 1
        kl0 = ic(q, 2) - pm%start + 1
        k1 = ic(q, 2) + 1
        if (k1 == n) k1 = 0
        kl1 = k1 - pm%start + 1
        fx = fc(q, 1)
        fz = fc(q, 2)
        oi = 1
        if (ic(q, 1) == n - 1) oi = 1 - n
        wm = m(p)*inv_vol
        gx = 1.0_dp - fx
        if (kl0 >= 1 .and. kl0 <= nloc) then
          ok = ic(q, 1) + row*(kl0 - 1)
          wz = (1.0_dp - fz)*wm
          r(ok) = r(ok) + gx*wz
          r(ok + oi) = r(ok + oi) + fx*wz
        end if
        if (kl1 >= 1 .and. kl1 <= nloc) then
          ok = ic(q, 1) + row*(kl1 - 1)
          wz = fz*wm
          r(ok) = r(ok) + gx*wz
          r(ok + oi) = r(ok + oi) + fx*wz
        end if
      end do
    end do
  end subroutine deposit_2d

  !> 3D CIC deposit into this rank's planes, addressing the mesh as one linear array
  !> (r(0:), first axis padded to n1pad): one base index per particle and constant corner
  !> offsets, the weights factorised (x y products once, then times each plane's weight).
  subroutine deposit_3d(pm, x, m, inv_vol, r)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :), m(:), inv_vol
    real(dp), intent(inout) :: r(0:*)
    integer :: p, p0, q, nb, ic(blk, 3), n, nloc, kl0, kl1, k1
    integer(i8) :: b, oi, oj, ok, row, plane
    real(dp) :: fc(blk, 3), fx, fy, fz, gx, gy, wm, w00, w10, w01, w11, wz
    logical :: in0, in1
    n = pm%n
    nloc = pm%nloc
    row = pm%n1pad
    plane = row*pm%nax(2)
    do p0 = 1, size(m), blk
      nb = min(blk, size(m) - p0 + 1)
      call block_cells(pm, x, p0, nb, ic, fc)
      do q = 1, nb
        p = p0 + q - 1
        kl0 = ic(q, 3) - pm%start + 1
        k1 = ic(q, 3) + 1
        if (k1 == n) k1 = 0
        kl1 = k1 - pm%start + 1
        in0 = kl0 >= 1 .and. kl0 <= nloc
        in1 = kl1 >= 1 .and. kl1 <= nloc
        if (.not. (in0 .or. in1)) cycle
        fx = fc(q, 1)
        fy = fc(q, 2)
        fz = fc(q, 3)
        oi = 1
        if (ic(q, 1) == n - 1) oi = 1 - n
        oj = row
        if (ic(q, 2) == n - 1) oj = row*(1 - n)
        wm = m(p)*inv_vol
        gx = 1.0_dp - fx
        gy = (1.0_dp - fy)*wm
        fy = fy*wm
        w00 = gx*gy
        w10 = fx*gy
        w01 = gx*fy
        w11 = fx*fy
        b = ic(q, 1) + row*ic(q, 2)
        if (in0) then
          ok = b + plane*(kl0 - 1)
          wz = 1.0_dp - fz
          r(ok) = r(ok) + w00*wz
          r(ok + oi) = r(ok + oi) + w10*wz
          r(ok + oj) = r(ok + oj) + w01*wz
          r(ok + oi + oj) = r(ok + oi + oj) + w11*wz
        end if
        if (in1) then
          ok = b + plane*(kl1 - 1)
          r(ok) = r(ok) + w00*fz
          r(ok + oi) = r(ok + oi) + w10*fz
          r(ok + oj) = r(ok + oj) + w01*fz
          r(ok + oi + oj) = r(ok + oi + oj) + w11*fz
        end if
      end do
    end do
  end subroutine deposit_3d

  !> acc(1:ndim, p) = CIC-interpolated mesh acceleration and pot(p) = potential, from this
  !> rank's planes only (a partial sum when the cloud straddles a slab edge).  Each plane's
  !> contribution is summed separately and then added, so the grouping of the floating-point
  !> sums is the same on any number of ranks.
  subroutine interpolate(pm, x, acc, pot)
    type(pm_t), intent(inout) :: pm
    real(dp), intent(in) :: x(:, :)
    real(dp), intent(out) :: acc(:, :)
    real(dp), intent(out), optional :: pot(:)
    integer :: p, p0, q, nb, ic(blk, 3), i0, i1, n, nloc
    real(dp) :: fc(blk, 3), fx, gx, t0
    logical :: want_pot
    t0 = MPI_Wtime()
    n = pm%n
    nloc = pm%nloc
    want_pot = present(pot)
    if (pm%tsc) then
      if (pm%ndim == 2) then
        call interp_tsc_2d(pm, x, acc, pot)
      else
        call interp_tsc(pm, x, acc, pot)
      end if
      pm%seconds(PM_PH_INTERP) = pm%seconds(PM_PH_INTERP) + (MPI_Wtime() - t0)
      return
    end if
    associate (a => pm%accm, phi => pm%phi)
      select case (pm%ndim)
      case (1)
        do p0 = 1, size(x, 2), blk
          nb = min(blk, size(x, 2) - p0 + 1)
          call block_cells(pm, x, p0, nb, ic, fc)
          do q = 1, nb
            p = p0 + q - 1
            i0 = ic(q, 1)
            fx = fc(q, 1)
            i1 = i0 + 1
            if (i1 == n) i1 = 0
            gx = 1.0_dp - fx
            acc(1, p) = gx*a(1, i0 + 1, 1, 1) + fx*a(1, i1 + 1, 1, 1)
            if (want_pot) pot(p) = gx*phi(i0 + 1, 1, 1) + fx*phi(i1 + 1, 1, 1)
          end do
        end do
      case (2)
        call interp_2d(pm, x, acc, pot)
      case default
        if (want_pot) then
          call interp_3d_pot(pm, x, acc, pot)
        else
          call interp_3d(pm, x, acc, pm%accm)
        end if
      end select
    end associate
    pm%seconds(PM_PH_INTERP) = pm%seconds(PM_PH_INTERP) + (MPI_Wtime() - t0)
  end subroutine interpolate

  !> 2D: the finite-difference gradient of the potential interpolated straight to the
  !> particles (no acceleration mesh: with one particle per several cells, writing and
  !> re-reading it cost more than the extra stencil arithmetic).  Per plane c of the cloud
  !> (this rank's planes only), v_c = w_c [(1-f) D phi(i0, c) + f D phi(i1, c)] with D the
  !> 2- or 4-point difference along x (periodic) and along the slab axis (ghost planes);
  !> acc = v_k0 + v_k1, the same grouping on any number of ranks.
  subroutine interp_2d(pm, x, acc, pot)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :)
    real(dp), intent(out) :: acc(:, :)
    real(dp), intent(out), optional :: pot(:)
    integer :: p, p0, q, nb, ic(blk, 3), n, nloc, kl0, kl1, k1, i0, i1, im2, im1, ip2, ip3, kk
    real(dp) :: fc(blk, 3), fx, fz, gx, c1, c2, w, ax, az, sx(2), sz(2), sp(2)
    real(dp) :: a(-2:3), b(-2:3), ax0, ax1, az0, az1
    logical :: want_pot, inside(2)
    n = pm%n
    nloc = pm%nloc
    want_pot = present(pot)
    call gradient_coefficients(pm, c1, c2)
    associate (phi => pm%phi)
      do p0 = 1, size(x, 2), blk
        nb = min(blk, size(x, 2) - p0 + 1)
        call block_cells(pm, x, p0, nb, ic, fc)
        do q = 1, nb
          p = p0 + q - 1
          kl0 = ic(q, 2) - pm%start + 1
          k1 = ic(q, 2) + 1
          if (k1 == n) k1 = 0
          kl1 = k1 - pm%start + 1
          inside(1) = kl0 >= 1 .and. kl0 <= nloc
          inside(2) = kl1 >= 1 .and. kl1 <= nloc
          fx = fc(q, 1)
          fz = fc(q, 2)
          gx = 1.0_dp - fx
          i0 = ic(q, 1) + 1                     ! 1-based
          if (i0 >= 3 .and. i0 <= n - 3) then   ! i0-2 .. i0+3 inside: no wrap
            im2 = i0 - 2; im1 = i0 - 1; i1 = i0 + 1; ip2 = i0 + 2; ip3 = i0 + 3
          else
            im2 = pm%im2(i0); im1 = pm%im1(i0); i1 = pm%ip1(i0); ip2 = pm%ip2(i0); ip3 = pm%ip2(i1)
          end if
          if (inside(1) .and. inside(2) .and. kl1 == kl0 + 1) then
            ! both planes here and adjacent (all but the slab edges): the same sums as below,
            ! each mesh value loaded once (columns i0, i1 on planes kl0-2 .. kl0+3)
            kk = kl0
            a = phi(i0, 1, kk - 2:kk + 3)
            b = phi(i1, 1, kk - 2:kk + 3)
            ax0 = gx*(c1*(b(0) - phi(im1, 1, kk)) + c2*(phi(ip2, 1, kk) - phi(im2, 1, kk))) &
                  + fx*(c1*(phi(ip2, 1, kk) - a(0)) + c2*(phi(ip3, 1, kk) - phi(im1, 1, kk)))
            az0 = gx*(c1*(a(1) - a(-1)) + c2*(a(2) - a(-2))) + fx*(c1*(b(1) - b(-1)) + c2*(b(2) - b(-2)))
            ax1 = gx*(c1*(b(1) - phi(im1, 1, kk + 1)) + c2*(phi(ip2, 1, kk + 1) - phi(im2, 1, kk + 1))) &
                  + fx*(c1*(phi(ip2, 1, kk + 1) - a(1)) + c2*(phi(ip3, 1, kk + 1) - phi(im1, 1, kk + 1)))
            az1 = gx*(c1*(a(2) - a(0)) + c2*(a(3) - a(-1))) + fx*(c1*(b(2) - b(0)) + c2*(b(3) - b(-1)))
            w = 1.0_dp - fz
            acc(1, p) = w*ax0 + fz*ax1
            acc(2, p) = w*az0 + fz*az1
            if (want_pot) pot(p) = w*(gx*a(0) + fx*b(0)) + fz*(gx*a(1) + fx*b(1))
            cycle
          end if
          sx = 0.0_dp
          sz = 0.0_dp
          sp = 0.0_dp
          if (inside(1)) then
            kk = kl0
            w = 1.0_dp - fz
            ax = gx*(c1*(phi(i1, 1, kk) - phi(im1, 1, kk)) + c2*(phi(ip2, 1, kk) - phi(im2, 1, kk))) &
                 + fx*(c1*(phi(ip2, 1, kk) - phi(i0, 1, kk)) + c2*(phi(ip3, 1, kk) - phi(im1, 1, kk)))
            az = gx*(c1*(phi(i0, 1, kk + 1) - phi(i0, 1, kk - 1)) + c2*(phi(i0, 1, kk + 2) - phi(i0, 1, kk - 2))) &
                 + fx*(c1*(phi(i1, 1, kk + 1) - phi(i1, 1, kk - 1)) + c2*(phi(i1, 1, kk + 2) - phi(i1, 1, kk - 2)))
            sx(1) = w*ax
            sz(1) = w*az
            if (want_pot) sp(1) = w*(gx*phi(i0, 1, kk) + fx*phi(i1, 1, kk))
          end if
          if (inside(2)) then
            kk = kl1
            w = fz
            ax = gx*(c1*(phi(i1, 1, kk) - phi(im1, 1, kk)) + c2*(phi(ip2, 1, kk) - phi(im2, 1, kk))) &
                 + fx*(c1*(phi(ip2, 1, kk) - phi(i0, 1, kk)) + c2*(phi(ip3, 1, kk) - phi(im1, 1, kk)))
            az = gx*(c1*(phi(i0, 1, kk + 1) - phi(i0, 1, kk - 1)) + c2*(phi(i0, 1, kk + 2) - phi(i0, 1, kk - 2))) &
                 + fx*(c1*(phi(i1, 1, kk + 1) - phi(i1, 1, kk - 1)) + c2*(phi(i1, 1, kk + 2) - phi(i1, 1, kk - 2)))
            sx(2) = w*ax
            sz(2) = w*az
            if (want_pot) sp(2) = w*(gx*phi(i0, 1, kk) + fx*phi(i1, 1, kk))
          end if
          acc(1, p) = sx(1) + sx(2)
          acc(2, p) = sz(1) + sz(2)
          if (want_pot) pot(p) = sp(1) + sp(2)
        end do
      end do
    end associate
  end subroutine interp_2d

  !> 3D CIC interpolation of the acceleration mesh (no potential): plane by plane partial
  !> sums (see interpolate), the mesh addressed linearly (a(0:), three doubles per point)
  !> with one base index per particle and constant corner offsets.
  subroutine interp_3d(pm, x, acc, a)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :)
    real(dp), intent(out) :: acc(:, :)
    real(dp), intent(in) :: a(0:*)
    integer :: p, p0, q, nb, ic(blk, 3), n, nloc, kl0, kl1, k1
    integer(i8) :: b, oi, oj, ok, row, plane
    real(dp) :: fc(blk, 3), fx, fy, fz, gx, gy, w00, w10, w01, w11, wz, ax, ay, az, bx, by, bz
    n = pm%n
    nloc = pm%nloc
    row = 3_i8*n
    plane = row*pm%nax(2)
    do p0 = 1, size(x, 2), blk
      nb = min(blk, size(x, 2) - p0 + 1)
      call block_cells(pm, x, p0, nb, ic, fc)
      do q = 1, nb
        p = p0 + q - 1
        kl0 = ic(q, 3) - pm%start + 1
        k1 = ic(q, 3) + 1
        if (k1 == n) k1 = 0
        kl1 = k1 - pm%start + 1
        fx = fc(q, 1)
        fy = fc(q, 2)
        fz = fc(q, 3)
        oi = 3
        if (ic(q, 1) == n - 1) oi = 3_i8*(1 - n)
        oj = row
        if (ic(q, 2) == n - 1) oj = row*(1 - n)
        gx = 1.0_dp - fx
        gy = 1.0_dp - fy
        w00 = gx*gy
        w10 = fx*gy
        w01 = gx*fy
        w11 = fx*fy
        b = 3_i8*ic(q, 1) + row*ic(q, 2)
        ax = 0.0_dp; ay = 0.0_dp; az = 0.0_dp
        bx = 0.0_dp; by = 0.0_dp; bz = 0.0_dp
        if (kl0 >= 1 .and. kl0 <= nloc) then
          ok = b + plane*(kl0 - 1)
          wz = 1.0_dp - fz
          ax = (w00*wz)*a(ok) + (w10*wz)*a(ok + oi) + (w01*wz)*a(ok + oj) + (w11*wz)*a(ok + oi + oj)
          ay = (w00*wz)*a(ok + 1) + (w10*wz)*a(ok + oi + 1) + (w01*wz)*a(ok + oj + 1) &
               + (w11*wz)*a(ok + oi + oj + 1)
          az = (w00*wz)*a(ok + 2) + (w10*wz)*a(ok + oi + 2) + (w01*wz)*a(ok + oj + 2) &
               + (w11*wz)*a(ok + oi + oj + 2)
        end if
        if (kl1 >= 1 .and. kl1 <= nloc) then
          ok = b + plane*(kl1 - 1)
          bx = (w00*fz)*a(ok) + (w10*fz)*a(ok + oi) + (w01*fz)*a(ok + oj) + (w11*fz)*a(ok + oi + oj)
          by = (w00*fz)*a(ok + 1) + (w10*fz)*a(ok + oi + 1) + (w01*fz)*a(ok + oj + 1) &
               + (w11*fz)*a(ok + oi + oj + 1)
          bz = (w00*fz)*a(ok + 2) + (w10*fz)*a(ok + oi + 2) + (w01*fz)*a(ok + oj + 2) &
               + (w11*fz)*a(ok + oi + oj + 2)
        end if
        acc(1, p) = ax + bx
        acc(2, p) = ay + by
        acc(3, p) = az + bz
      end do
    end do
  end subroutine interp_3d

  !> 3D CIC interpolation of the acceleration and the potential.
  subroutine interp_3d_pot(pm, x, acc, pot)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :)
    real(dp), intent(out) :: acc(:, :), pot(:)
    integer :: p, p0, q, nb, ic(blk, 3), i0, i1, j0, j1, k0, k1, kl0, kl1, n, nloc
    real(dp) :: fc(blk, 3), fx, fy, fz, gx, gy, gz, w00, w10, w01, w11
    real(dp) :: v0(4), v1(4)
    logical, parameter :: want_pot = .true.
    n = pm%n
    nloc = pm%nloc
    associate (a => pm%accm, phi => pm%phi)
        do p0 = 1, size(x, 2), blk
          nb = min(blk, size(x, 2) - p0 + 1)
          call block_cells(pm, x, p0, nb, ic, fc)
          do q = 1, nb
            p = p0 + q - 1
            i0 = ic(q, 1)
            fx = fc(q, 1)
            j0 = ic(q, 2)
            fy = fc(q, 2)
            k0 = ic(q, 3)
            fz = fc(q, 3)
            i1 = i0 + 1
            if (i1 == n) i1 = 0
            j1 = j0 + 1
            if (j1 == n) j1 = 0
            k1 = k0 + 1
            if (k1 == n) k1 = 0
            kl0 = k0 - pm%start + 1
            kl1 = k1 - pm%start + 1
            gx = 1.0_dp - fx
            gy = 1.0_dp - fy
            gz = 1.0_dp - fz
            v0 = 0.0_dp
            v1 = 0.0_dp
            if (kl0 >= 1 .and. kl0 <= nloc) then
              w00 = gx*gy*gz
              w10 = fx*gy*gz
              w01 = gx*fy*gz
              w11 = fx*fy*gz
              v0(1:3) = w00*a(:, i0 + 1, j0 + 1, kl0) + w10*a(:, i1 + 1, j0 + 1, kl0) &
                        + w01*a(:, i0 + 1, j1 + 1, kl0) + w11*a(:, i1 + 1, j1 + 1, kl0)
              if (want_pot) v0(4) = w00*phi(i0 + 1, j0 + 1, kl0) + w10*phi(i1 + 1, j0 + 1, kl0) &
                                    + w01*phi(i0 + 1, j1 + 1, kl0) + w11*phi(i1 + 1, j1 + 1, kl0)
            end if
            if (kl1 >= 1 .and. kl1 <= nloc) then
              w00 = gx*gy*fz
              w10 = fx*gy*fz
              w01 = gx*fy*fz
              w11 = fx*fy*fz
              v1(1:3) = w00*a(:, i0 + 1, j0 + 1, kl1) + w10*a(:, i1 + 1, j0 + 1, kl1) &
                        + w01*a(:, i0 + 1, j1 + 1, kl1) + w11*a(:, i1 + 1, j1 + 1, kl1)
              if (want_pot) v1(4) = w00*phi(i0 + 1, j0 + 1, kl1) + w10*phi(i1 + 1, j0 + 1, kl1) &
                                    + w01*phi(i0 + 1, j1 + 1, kl1) + w11*phi(i1 + 1, j1 + 1, kl1)
            end if
            acc(1, p) = v0(1) + v1(1)
            acc(2, p) = v0(2) + v1(2)
            acc(3, p) = v0(3) + v1(3)
            if (want_pot) pot(p) = v0(4) + v1(4)
          end do
        end do
    end associate
  end subroutine interp_3d_pot

  ! ------------------------------------------------------------------ TSC (assignment = 'tsc')
  ! Triangular-shaped cloud (Hockney & Eastwood 5-3): a particle at s = x/Delta has the nearest
  ! mesh point i0 = nint(s) (mod N) and d = s - i0 in [-1/2, 1/2); with f = d + 1/2 in [0, 1)
  ! the weights of the points i0-1, i0, i0+1 are (1-f)^2/2, 3/4 - d^2, f^2/2 per dimension
  ! (window sinc^3(k Delta/2)).  Deposit and interpolation use the same numbers, so momentum
  ! is conserved to round-off.  Along the slab axis a cloud touches the three planes
  ! i0-1 .. i0+1; each rank deposits into and interpolates from its own planes only (route_out
  ! sends the particle to every other owner of one of them), plane by plane as CIC.

  !> TSC cell of a coordinate: s = x/Delta + 1/2, i0 = floor(s) mod N (the nearest mesh
  !> point, 0-based), f = s - floor(s).  The single definition of the routing and both kernels.
  pure subroutine cell_of_tsc(pm, xd, i0, f)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: xd
    integer, intent(out) :: i0
    real(dp), intent(out) :: f
    real(dp) :: s, fl
    s = xd*pm%inv_delta + 0.5_dp
    if (s >= 0.0_dp .and. s < pm%rn) then
      i0 = int(s)
      f = s - real(i0, dp)
    else
      fl = aint(s)
      if (fl > s) fl = fl - 1.0_dp
      f = s - fl
      call wrap_cell(pm, fl, i0)
    end if
  end subroutine cell_of_tsc

  !> cell_of_tsc for the particles p0 .. p0+nb-1 (as block_cells).
  subroutine block_cells_tsc(pm, x, p0, nb, ic, fc)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :)
    integer, intent(in) :: p0, nb
    integer, intent(out) :: ic(blk, 3)
    real(dp), intent(out) :: fc(blk, 3)
    real(dp) :: s, top, rn, inv, smin, smax
    integer :: d, q
    rn = pm%rn
    inv = pm%inv_delta
    top = rn - 0.5_dp
    do d = 1, pm%ndim
      smin = 0.0_dp
      smax = 0.0_dp
      do q = 1, nb
        s = x(d, p0 + q - 1)*inv + 0.5_dp
        smin = min(smin, s)
        smax = max(smax, s)
        ic(q, d) = int(min(max(s, 0.0_dp), top))
        fc(q, d) = s - real(ic(q, d), dp)
      end do
      if (smin < 0.0_dp .or. smax >= rn) then
        do q = 1, nb
          call cell_of_tsc(pm, x(d, p0 + q - 1), ic(q, d), fc(q, d))
        end do
      end if
    end do
  end subroutine block_cells_tsc

  !> The three mesh points (1-based, periodic) and TSC weights of one coordinate.
  pure subroutine tsc_axis(n, i0, f, idx, w)
    integer, intent(in) :: n, i0
    real(dp), intent(in) :: f
    integer, intent(out) :: idx(3)
    real(dp), intent(out) :: w(3)
    idx(2) = i0 + 1
    idx(1) = i0
    if (idx(1) == 0) idx(1) = n
    idx(3) = i0 + 2
    if (idx(3) > n) idx(3) = 1
    w(1) = 0.5_dp*(1.0_dp - f)**2
    w(2) = 0.75_dp - (f - 0.5_dp)**2
    w(3) = 0.5_dp*f*f
  end subroutine tsc_axis

  !> The (up to) three planes of axis 3 of a TSC cloud: local indices kl(1:nz), weights wz;
  !> kl = 0 where the plane is not this rank's.  1D: one plane of weight 1.
  pure subroutine tsc_planes(pm, k0, f, nz, kl, wz)
    type(pm_t), intent(in) :: pm
    integer, intent(in) :: k0
    real(dp), intent(in) :: f
    integer, intent(out) :: nz, kl(3)
    real(dp), intent(out) :: wz(3)
    integer :: c
    if (.not. pm%distributed) then
      nz = 1
      kl = 1
      wz = [1.0_dp, 0.0_dp, 0.0_dp]
      return
    end if
    nz = 3
    call tsc_axis(pm%n, k0, f, kl, wz)
    do c = 1, 3
      kl(c) = kl(c) - pm%start          ! global 1-based -> local
      if (kl(c) < 1 .or. kl(c) > pm%nloc) kl(c) = 0
    end do
  end subroutine tsc_planes

  !> TSC density into this rank's planes (all dimensions).
  subroutine deposit_tsc(pm, x, m, inv_vol, r)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :), m(:), inv_vol
    real(dp), intent(inout) :: r(:, :, :)
    integer :: p, p0, q, nb, ic(blk, 3), n, nd, ny, nz, c, j, ix(3), iy(3), kl(3)
    real(dp) :: fc(blk, 3), wx(3), wy(3), wz(3), wm, wjz
    n = pm%n
    nd = pm%ndim
    ny = 1
    iy = 1
    wy = [1.0_dp, 0.0_dp, 0.0_dp]
    if (nd == 3) ny = 3
    do p0 = 1, size(m), blk
      nb = min(blk, size(m) - p0 + 1)
      call block_cells_tsc(pm, x, p0, nb, ic, fc)
      do q = 1, nb
        p = p0 + q - 1
        call tsc_planes(pm, ic(q, nd), fc(q, nd), nz, kl, wz)
        if (all(kl(1:nz) == 0)) cycle
        call tsc_axis(n, ic(q, 1), fc(q, 1), ix, wx)
        if (nd == 3) call tsc_axis(n, ic(q, 2), fc(q, 2), iy, wy)
        wm = m(p)*inv_vol
        do c = 1, nz
          if (kl(c) == 0) cycle
          do j = 1, ny
            wjz = (wz(c)*wy(j))*wm
            r(ix(1), iy(j), kl(c)) = r(ix(1), iy(j), kl(c)) + wx(1)*wjz
            r(ix(2), iy(j), kl(c)) = r(ix(2), iy(j), kl(c)) + wx(2)*wjz
            r(ix(3), iy(j), kl(c)) = r(ix(3), iy(j), kl(c)) + wx(3)*wjz
          end do
        end do
      end do
    end do
  end subroutine deposit_tsc

  !> 1D and 3D TSC interpolation of the acceleration mesh (and the potential) from this
  !> rank's planes, one partial sum per plane, added in plane order (see interpolate).
  subroutine interp_tsc(pm, x, acc, pot)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :)
    real(dp), intent(out) :: acc(:, :)
    real(dp), intent(out), optional :: pot(:)
    integer :: p, p0, q, nb, ic(blk, 3), n, nd, ny, nz, c, i, j, ix(3), iy(3), kl(3)
    real(dp) :: fc(blk, 3), wx(3), wy(3), wz(3), w, v(4, 3), u(4)
    logical :: want_pot
    n = pm%n
    nd = pm%ndim
    want_pot = present(pot)
    ny = 1
    iy = 1
    wy = [1.0_dp, 0.0_dp, 0.0_dp]
    if (nd == 3) ny = 3
    associate (a => pm%accm, phi => pm%phi)
      do p0 = 1, size(x, 2), blk
        nb = min(blk, size(x, 2) - p0 + 1)
        call block_cells_tsc(pm, x, p0, nb, ic, fc)
        do q = 1, nb
          p = p0 + q - 1
          call tsc_planes(pm, ic(q, nd), fc(q, nd), nz, kl, wz)
          call tsc_axis(n, ic(q, 1), fc(q, 1), ix, wx)
          if (nd == 3) call tsc_axis(n, ic(q, 2), fc(q, 2), iy, wy)
          v = 0.0_dp
          do c = 1, nz
            if (kl(c) == 0) cycle
            do j = 1, ny
              u = 0.0_dp
              do i = 1, 3
                u(1:nd) = u(1:nd) + wx(i)*a(:, ix(i), iy(j), kl(c))
                if (want_pot) u(4) = u(4) + wx(i)*phi(ix(i), iy(j), kl(c))
              end do
              w = wz(c)*wy(j)
              v(:, c) = v(:, c) + w*u
            end do
          end do
          acc(:, p) = (v(1:nd, 1) + v(1:nd, 2)) + v(1:nd, 3)
          if (want_pot) pot(p) = (v(4, 1) + v(4, 2)) + v(4, 3)
        end do
      end do
    end associate
  end subroutine interp_tsc

  !> 2D TSC interpolation of the finite differences of the potential (no acceleration
  !> mesh, as interp_2d): per own plane c of the cloud, v_c = w_c sum_i wx_i D phi(ix_i, c).
  subroutine interp_tsc_2d(pm, x, acc, pot)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :)
    real(dp), intent(out) :: acc(:, :)
    real(dp), intent(out), optional :: pot(:)
    integer :: p, p0, q, nb, ic(blk, 3), n, nz, c, i, ix(3), kl(3), kk, ii
    real(dp) :: fc(blk, 3), wx(3), wz(3), c1, c2, v(3, 3), ax, az, ap
    logical :: want_pot
    n = pm%n
    want_pot = present(pot)
    call gradient_coefficients(pm, c1, c2)
    associate (phi => pm%phi, ip1 => pm%ip1, im1 => pm%im1, ip2 => pm%ip2, im2 => pm%im2)
      do p0 = 1, size(x, 2), blk
        nb = min(blk, size(x, 2) - p0 + 1)
        call block_cells_tsc(pm, x, p0, nb, ic, fc)
        do q = 1, nb
          p = p0 + q - 1
          call tsc_planes(pm, ic(q, 2), fc(q, 2), nz, kl, wz)
          call tsc_axis(n, ic(q, 1), fc(q, 1), ix, wx)
          v = 0.0_dp
          do c = 1, nz
            kk = kl(c)
            if (kk == 0) cycle
            ax = 0.0_dp
            az = 0.0_dp
            ap = 0.0_dp
            do i = 1, 3
              ii = ix(i)
              ax = ax + wx(i)*(c1*(phi(ip1(ii), 1, kk) - phi(im1(ii), 1, kk)) &
                               + c2*(phi(ip2(ii), 1, kk) - phi(im2(ii), 1, kk)))
              az = az + wx(i)*(c1*(phi(ii, 1, kk + 1) - phi(ii, 1, kk - 1)) &
                               + c2*(phi(ii, 1, kk + 2) - phi(ii, 1, kk - 2)))
              if (want_pot) ap = ap + wx(i)*phi(ii, 1, kk)
            end do
            v(1, c) = wz(c)*ax
            v(2, c) = wz(c)*az
            v(3, c) = wz(c)*ap
          end do
          acc(1, p) = (v(1, 1) + v(1, 2)) + v(1, 3)
          acc(2, p) = (v(2, 1) + v(2, 2)) + v(2, 3)
          if (want_pot) pot(p) = (v(3, 1) + v(3, 2)) + v(3, 3)
        end do
      end do
    end associate
  end subroutine interp_tsc_2d

end module asph_pm_clouds
