!> The SPH sums (namelist group `&hydro`): density, and the momentum and energy
!> equations with artificial viscosity, over one list of pairs (PHYSICS.md §2.2-2.5).
!>
!> The loop is written once.  The flavour (asph_flavour, selected by `kind`) supplies the
!> pair kernel W_ij = (W_i(x_ij) + W_j(x_ij))/2, its gradient and the viscosity's mu: SPH
!> with a scalar h (W_i = C_D h_i^-D exp(-r^2/h_i^2), grad = -2 W_i x/h_i^2), ASPH with the
!> metric M_i (W_i = C_D sqrt(det M_i) exp(-x^T M_i x), grad = -2 W_i M_i x, §3.1).  Both
!> gradients are antisymmetric in i <-> j, so every pair force conserves momentum exactly.
!>
!> Slab decomposition: the pair list holds every pair with at least one of this rank's
!> particles (1..gas%n), the others being halo copies; the sums are complete for the own
!> particles, and whatever accumulates on a halo copy is discarded (its owner has the
!> complete sum).  No reduction over ranks is needed.
module asph_hydro
  use asph_kinds, only: dp, max_dim, msg_len
  use asph_errors, only: ERR_INPUT, raise_error
  use asph_box, only: box_t
  use asph_particles, only: gas_t
  use asph_neighbours, only: pairs_t
  use asph_physics, only: HYDRO_SPH, HYDRO_ASPH
  use asph_flavour, only: flavour_kernel_constants
  use asph_kernel, only: eta_max2, kernel_w_grad_factor
  use asph_viscosity, only: viscosity_params_t, monaghan_pi, balsara_factor
  use asph_matrix, only: inverse, sym_quadratic
  implicit none
  private
  public :: hydro_params_t, read_hydro_nml, write_hydro_nml, density_sum, force_sum, equation_of_state, &
            force_options_t, aniso_pair_gradient

  !> What the force loop computes besides the forces (set by the integrator from the
  !> scene's physics: only what is needed is done).
  type :: force_options_t
    integer :: flavour = HYDRO_SPH !< the hydro flavour (physics_t%hydro_kind): its pair kernel
    logical :: viscous = .true.    !< any artificial viscosity
    logical :: switched = .false.  !< viscosity only for pairs with a particle's switch on
    logical :: heat_switched = .false.  !< a pair's viscous heat to the switched-on particle(s) only
    logical :: balsara = .false.   !< Balsara shear limiter (needs gas%sigma)
    logical :: gradient = .false.  !< compute gas%sigma, the linearly exact velocity gradient
    logical :: moments = .false.   !< compute psi, the ideal-H second moments
    logical :: divv = .true.       !< compute gas%divv (SPH's h prediction, the bins' density prediction)
    real(dp) :: dt_cross = 0.0_dp  !< flag pairs that would cross within this time (0: off)
    !> time bins: each particle's own step; a pair is flagged when it would cross within the
    !> longer of its two steps (or dt_cross)
    real(dp), allocatable :: dt_own(:)
    real(dp) :: hubble = 0.0_dp    !< d ln a / d tau: the Hubble flow in the viscosity (eq. 2.5)
  end type force_options_t

  type :: hydro_params_t
    real(dp) :: gamma = 5.0_dp/3.0_dp   !< adiabatic index of the ideal gas
  end type hydro_params_t

contains

  subroutine read_hydro_nml(unit, p, ierr)
    integer, intent(in) :: unit
    type(hydro_params_t), intent(inout) :: p
    integer, intent(out) :: ierr
    real(dp) :: gamma
    integer :: ios
    character(len=msg_len) :: iom
    namelist /hydro/ gamma
    gamma = p%gamma
    ierr = 0
    rewind(unit)
    read(unit, nml=hydro, iostat=ios, iomsg=iom)
    if (ios > 0) then
      call raise_error(ERR_INPUT, 'scene group &hydro: '//trim(iom), ierr)
      return
    end if
    if (.not. (gamma > 1.0_dp)) then
      call raise_error(ERR_INPUT, 'scene group &hydro: gamma must be > 1', ierr)
      return
    end if
    p%gamma = gamma
  end subroutine read_hydro_nml

  subroutine write_hydro_nml(unit, p)
    integer, intent(in) :: unit
    type(hydro_params_t), intent(in) :: p
    real(dp) :: gamma
    namelist /hydro/ gamma
    gamma = p%gamma
    write(unit, nml=hydro)
  end subroutine write_hydro_nml

  !> rho_i = sum_j m_j W_ij, self term included (eq. 2.3).  With `active` (time bins) only
  !> the active particles' densities are summed (the pairs with an active particle); the
  !> others keep theirs (predicted by the integrator).  `subset` (with `active`): the
  !> indices of the pairs with an active member (asph_neighbours' active_pairs), the only
  !> ones visited.
  subroutine density_sum(box, gas, pairs, flavour, active, subset)
    type(box_t), intent(in) :: box
    type(gas_t), intent(inout) :: gas
    type(pairs_t), intent(in) :: pairs
    integer, intent(in) :: flavour
    logical, intent(in), optional :: active(:)
    integer, intent(in), optional :: subset(:)
    integer :: k, kk, nloop, i, j, ndim, a, i_cur
    real(dp) :: dx(max_dim), w, half(max_dim), rho_i
    real(dp), allocatable :: norm_h(:), inv_h2(:), rho_kept(:)

    ndim = box%ndim
    half = nearest_image_bound(box)
    call flavour_kernel_constants(flavour, ndim, gas, norm_h, inv_h2)
    if (present(active)) rho_kept = gas%rho
    gas%rho = 0.0_dp
    dx = 0.0_dp
    nloop = pairs%n
    if (present(subset)) nloop = size(subset)
    i_cur = 0
    rho_i = 0.0_dp
    do kk = 1, nloop
      k = kk
      if (present(subset)) k = subset(kk)     ! the subset holds only pairs with an active member
      i = pairs%i(k)
      j = pairs%j(k)
      if (present(active) .and. .not. present(subset)) then
        if (.not. (active(i) .or. active(j))) cycle
      end if
      if (i /= i_cur) then    ! the lister's sum in a register over its run of pairs (as force_sum)
        if (i_cur > 0) gas%rho(i_cur) = rho_i
        i_cur = i
        rho_i = gas%rho(i)
      end if
      do a = 1, ndim        ! the nearest image: asph_box's min_image, bit for bit (written out
        dx(a) = gas%x(a, i) - gas%x(a, j)      ! to inline; anint(dx/L) = 0 below half the box)
        if (abs(dx(a)) >= half(a)) dx(a) = dx(a) - box%size(a)*anint(dx(a)/box%size(a))
      end do
      w = flavour_pair_w(flavour, ndim, gas, i, j, dx, norm_h, inv_h2)
      rho_i = rho_i + gas%m(j)*w
      gas%rho(j) = gas%rho(j) + gas%m(i)*w
    end do
    if (i_cur > 0) gas%rho(i_cur) = rho_i
    gas%rho = gas%rho + gas%m*norm_h      ! self term W_i(0)
    if (present(active)) where (.not. active) gas%rho = rho_kept
  end subroutine density_sum

  !> P = (gamma - 1) rho u and c = sqrt(gamma P / rho) for energies u.
  pure subroutine equation_of_state(p, rho, u, pres, cs)
    type(hydro_params_t), intent(in) :: p
    real(dp), intent(in) :: rho(:), u(:)
    real(dp), intent(out) :: pres(:), cs(:)
    pres = (p%gamma - 1.0_dp)*rho*u
    cs = sqrt(p%gamma*pres/rho)
  end subroutine equation_of_state

  !> Accelerations, du/dt, div v and the largest viscous mu of each particle (eq. 2.3,
  !> 2.5, 3.2); on request the velocity gradient sigma (eq. 3.2, linearly exact:
  !> sigma = C B^-1, falling back to C where B is ill-conditioned), the ideal-H moments
  !> psi, and the shock-tracking approach flags.  The forces see the velocity gas%vf (in KDK
  !> the one predicted to the step's end); gas%pres and gas%cs must hold the equation of
  !> state at the force time.
  !> With `active` (time bins) only the active particles' results are computed (from the
  !> pairs with an active particle); the inactive ones keep those of their last evaluation.
  !> `subset`: as in density_sum, the pairs with an active member, the only ones visited.
  subroutine force_sum(box, gas, pairs, opt, vp, psi, active, subset)
    type(box_t), intent(in) :: box
    type(gas_t), intent(inout) :: gas
    type(pairs_t), intent(in) :: pairs
    type(force_options_t), intent(in) :: opt
    type(viscosity_params_t), intent(in) :: vp
    real(dp), intent(inout), optional :: psi(:, :, :)
    logical, intent(in), optional :: active(:)
    integer, intent(in), optional :: subset(:)
    type(gas_t) :: kept
    integer :: k, kk, nloop, i, j, a, b, ndim, nall
    real(dp) :: dx(max_dim), dv(max_dim), gw(max_dim), eta_i(max_dim), eta_j(max_dim), binv(max_dim, max_dim)
    real(dp) :: dvh(max_dim), vdotx_h, xg, vg, half(max_dim)
    real(dp) :: r2, wi, wj, vdotx, vdotg, q2i, q2j, mu_s, pi_ij, mu, fi, fj, common, vi, vj, share, dtc
    real(dp), allocatable :: norm_h(:), inv_h2(:), p_rho2(:), bmat(:, :, :), cmat(:, :, :), limiter(:), vol(:)
    logical :: ok, pair_viscous, touching
    integer :: i_cur                        ! the particle whose sums are held below
    real(dp) :: acc_i(max_dim), dudt_i, divv_i, mu_i, appr_i, b_i(max_dim, max_dim), c_i(max_dim, max_dim)

    ndim = box%ndim
    half = nearest_image_bound(box)
    call flavour_kernel_constants(opt%flavour, ndim, gas, norm_h, inv_h2)
    nall = size(gas%m)                      ! own particles and halo copies
    allocate(p_rho2(nall))
    p_rho2 = gas%pres/gas%rho**2
    if (opt%balsara) then
      allocate(limiter(nall))
      do i = 1, nall
        limiter(i) = balsara_factor(ndim, gas%sigma(:, :, i), gas%cs(i), gas%h(i))
      end do
    end if
    if (opt%gradient) then
      allocate(bmat(ndim, ndim, nall), cmat(ndim, ndim, nall))
      vol = gas%m/gas%rho                   ! each particle's volume m/rho, once
      bmat = 0.0_dp
      cmat = 0.0_dp
    end if
    if (present(active)) call keep_results(gas, opt, kept, .true.)
    if (opt%dt_cross > 0.0_dp) gas%approach = 0.0_dp
    gas%acc = 0.0_dp
    gas%dudt = 0.0_dp
    if (opt%divv) gas%divv = 0.0_dp
    if (opt%viscous) gas%mu_max = 0.0_dp     ! set only by viscous pairs below
    dv = 0.0_dp
    dx = 0.0_dp
    gw = 0.0_dp
    nloop = pairs%n
    if (present(subset)) nloop = size(subset)
    i_cur = 0
    do kk = 1, nloop
      k = kk
      if (present(subset)) k = subset(kk)     ! the subset holds only pairs with an active member
      i = pairs%i(k)
      j = pairs%j(k)
      if (present(active) .and. .not. present(subset)) then
        if (.not. (active(i) .or. active(j))) cycle
      end if
      ! the list runs through each lister's pairs in turn: i's sums stay in registers over
      ! its run (the same additions in the same order as in memory)
      if (i /= i_cur) call take_row(i)
      do a = 1, ndim        ! the nearest image: asph_box's min_image, bit for bit (written out
        dx(a) = gas%x(a, i) - gas%x(a, j)      ! to inline; anint(dx/L) = 0 below half the box)
        if (abs(dx(a)) >= half(a)) dx(a) = dx(a) - box%size(a)*anint(dx(a)/box%size(a))
      end do
      r2 = 0.0_dp
      do a = 1, ndim
        r2 = r2 + dx(a)*dx(a)
      end do
      ! the pair kernel's gradient grad_i W_ij = gw (eq. 2.2 / 3.2); a third of the listed
      ! pairs (the list's skin) do not touch and are left here
      call flavour_pair_gradient(opt%flavour, ndim, gas, i, j, dx, r2, norm_h, inv_h2, q2i, q2j, wi, wj, gw, &
                                 touching)
      if (.not. touching) cycle
      vdotx = 0.0_dp
      do a = 1, ndim
        dv(a) = gas%vf(a, i) - gas%vf(a, j)
        vdotx = vdotx + dv(a)*dx(a)
      end do

      vdotg = 0.0_dp
      do a = 1, ndim
        vdotg = vdotg + dv(a)*gw(a)              ! v_ij . grad_i W_ij, symmetric in i <-> j
      end do
      pi_ij = 0.0_dp
      pair_viscous = opt%viscous
      if (opt%switched) pair_viscous = gas%visc_on(i) > 0.0_dp .or. gas%visc_on(j) > 0.0_dp
      ! the viscosity sees the total relative velocity p_ij + Hdot x_ij (eq. 2.5); the
      ! heating below still uses p_ij, which keeps the energy bookkeeping exact
      vdotx_h = vdotx + opt%hubble*r2
      ! ... and only where the pair's viscous heat m Pi v_ij.grad W is positive: a sheared
      ! anisotropic kernel pair can approach (v.x < 0) with v.grad W < 0, whose "heat" would cool
      if (pair_viscous .and. vdotx_h < 0.0_dp .and. vdotg > 0.0_dp) then
        dvh = dv + opt%hubble*dx
        mu_s = flavour_pair_mu(opt%flavour, ndim, gas, i, j, dx, dvh, vdotx_h, r2, q2i, q2j, vp%eps2)
        call monaghan_pi(vp, mu_s, 0.5_dp*(gas%cs(i) + gas%cs(j)), 0.5_dp*(gas%rho(i) + gas%rho(j)), pi_ij, mu)
        if (opt%balsara) pi_ij = pi_ij*0.5_dp*(limiter(i) + limiter(j))
        mu_i = max(mu_i, mu)
        gas%mu_max(j) = max(gas%mu_max(j), mu)
      end if
      if (opt%dt_cross > 0.0_dp .and. vdotx_h < 0.0_dp) then
        dtc = opt%dt_cross
        if (allocated(opt%dt_own)) dtc = max(dtc, opt%dt_own(i), opt%dt_own(j))
        if (r2 < -vdotx_h*dtc) then            ! would cross within a step (§4.1 safety net)
          appr_i = 1.0_dp
          gas%approach(j) = 1.0_dp
        end if
      end if

      common = p_rho2(i) + p_rho2(j) + pi_ij
      do a = 1, ndim
        acc_i(a) = acc_i(a) - gas%m(j)*common*gw(a)
        gas%acc(a, j) = gas%acc(a, j) + gas%m(i)*common*gw(a)
      end do
      share = 0.5_dp      ! i's part of the pair's viscous heat (PHYSICS.md §4.1, asph_viscosity)
      if (opt%heat_switched .and. pi_ij > 0.0_dp) share = gas%visc_on(i)/(gas%visc_on(i) + gas%visc_on(j))
      fi = p_rho2(i) + share*pi_ij
      fj = p_rho2(j) + (1.0_dp - share)*pi_ij
      dudt_i = dudt_i + gas%m(j)*fi*vdotg
      gas%dudt(j) = gas%dudt(j) + gas%m(i)*fj*vdotg
      if (opt%divv) then
        divv_i = divv_i - gas%m(j)*vdotg
        gas%divv(j) = gas%divv(j) - gas%m(i)*vdotg
      end if

      if (opt%gradient) then   ! B = -sum V_j x_ij (x) grad W, C = -sum V_j v_ij (x) grad W
        vi = vol(i)
        vj = vol(j)
        do b = 1, ndim
          do a = 1, ndim
            xg = dx(a)*gw(b)            ! the same outer products serve i and j
            vg = dv(a)*gw(b)
            b_i(a, b) = b_i(a, b) - vj*xg
            bmat(a, b, j) = bmat(a, b, j) - vi*xg
            c_i(a, b) = c_i(a, b) - vj*vg
            cmat(a, b, j) = cmat(a, b, j) - vi*vg
          end do
        end do
      end if
      if (opt%moments .and. present(psi)) then   ! ideal-H: W-weighted eta directions (§3.4)
        if (wi > 0.0_dp) then
          call matvec(ndim, gas%gmap(:, :, i), dx, eta_i)
          call add_direction(psi(:, :, i), eta_i(1:ndim), wi/norm_h(i))
        end if
        if (wj > 0.0_dp) then
          call matvec(ndim, gas%gmap(:, :, j), dx, eta_j)
          call add_direction(psi(:, :, j), eta_j(1:ndim), wj/norm_h(j))
        end if
      end if
    end do
    call take_row(0)
    if (opt%divv) gas%divv = gas%divv/gas%rho
    if (opt%gradient) then
      do i = 1, gas%n
        call inverse(ndim, bmat(:, :, i), binv(1:ndim, 1:ndim), ok, 1e-3_dp)
        if (ok) then
          gas%sigma(:, :, i) = matmul(cmat(:, :, i), binv(1:ndim, 1:ndim))
        else
          gas%sigma(:, :, i) = cmat(:, :, i)     ! ill-conditioned B: the plain SPH estimate
        end if
      end do
    end if
    if (present(active)) call keep_results(gas, opt, kept, .false., active)
  contains
    !> Store the sums of particle i_cur (its run of pairs ends) and load those of inew.
    subroutine take_row(inew)
      integer, intent(in) :: inew
      if (i_cur > 0) then
        gas%acc(1:ndim, i_cur) = acc_i(1:ndim)
        gas%dudt(i_cur) = dudt_i
        if (opt%divv) gas%divv(i_cur) = divv_i
        if (opt%viscous) gas%mu_max(i_cur) = mu_i
        if (opt%dt_cross > 0.0_dp) gas%approach(i_cur) = appr_i
        if (opt%gradient) then
          bmat(:, :, i_cur) = b_i(1:ndim, 1:ndim)
          cmat(:, :, i_cur) = c_i(1:ndim, 1:ndim)
        end if
      end if
      i_cur = inew
      if (inew == 0) return
      acc_i(1:ndim) = gas%acc(1:ndim, inew)
      dudt_i = gas%dudt(inew)
      if (opt%divv) divv_i = gas%divv(inew)
      if (opt%viscous) mu_i = gas%mu_max(inew)
      if (opt%dt_cross > 0.0_dp) appr_i = gas%approach(inew)
      if (opt%gradient) then
        b_i(1:ndim, 1:ndim) = bmat(:, :, inew)
        c_i(1:ndim, 1:ndim) = cmat(:, :, inew)
      end if
    end subroutine take_row
  end subroutine force_sum

  !> Time bins: save (`save`) the force results of every particle, or put the saved ones
  !> back for the inactive particles, whose sums above were incomplete.  (psi is used only
  !> by the particle's own next density step, when it is active: nothing to keep.)
  subroutine keep_results(gas, opt, kept, save, active)
    type(gas_t), intent(inout) :: gas
    type(force_options_t), intent(in) :: opt
    type(gas_t), intent(inout) :: kept
    logical, intent(in) :: save
    logical, intent(in), optional :: active(:)
    integer :: i
    if (save) then
      kept%acc = gas%acc
      kept%dudt = gas%dudt
      if (opt%divv) kept%divv = gas%divv
      if (opt%viscous) kept%mu_max = gas%mu_max
      if (opt%gradient) kept%sigma = gas%sigma
      if (opt%dt_cross > 0.0_dp) kept%approach = gas%approach
      return
    end if
    do i = 1, size(gas%m)
      if (active(i)) cycle
      gas%acc(:, i) = kept%acc(:, i)
      gas%dudt(i) = kept%dudt(i)
      if (opt%divv) gas%divv(i) = kept%divv(i)
      if (opt%viscous) gas%mu_max(i) = kept%mu_max(i)
      if (opt%gradient) gas%sigma(:, :, i) = kept%sigma(:, :, i)
      if (opt%dt_cross > 0.0_dp) gas%approach(i) = kept%approach(i)
    end do
  end subroutine keep_results

  !> Half the box along each axis (periodic), beyond which a separation takes its nearer
  !> image; huge for walls (no image).
  pure function nearest_image_bound(box) result(half)
    type(box_t), intent(in) :: box
    real(dp) :: half(max_dim)
    half = huge(1.0_dp)
    if (box%periodic) half = 0.5_dp*box%size
  end function nearest_image_bound

  pure subroutine add_direction(psi, eta, w)
    real(dp), intent(inout) :: psi(:, :)
    real(dp), intent(in) :: eta(:), w
    real(dp) :: e2
    integer :: a, b
    e2 = dot_product(eta, eta)
    if (e2 <= 0.0_dp) return
    do b = 1, size(eta)
      do a = 1, size(eta)
        psi(a, b) = psi(a, b) + w*eta(a)*eta(b)/e2
      end do
    end do
  end subroutine add_direction

  ! the flavour's pair interactions (flavour_pair_w, flavour_pair_gradient, flavour_pair_mu)
  include 'asph_flavour_pairs.inc'
end module asph_hydro
