!> The SPH sums (namelist group `&hydro`): density, and the momentum and energy
!> equations with artificial viscosity, over one list of pairs (PHYSICS.md §2.2-2.5).
!>
!> The loop is written once.  The flavour (SPH now; ASPH adds a tensor kernel) supplies
!> the pair kernel W_ij = (W(x_ij, h_i) + W(x_ij, h_j))/2 and its gradient, which is
!> antisymmetric in i <-> j, so every pair force conserves momentum exactly.
module asph_hydro
  use asph_kinds, only: dp, max_dim, msg_len
  use asph_errors, only: ERR_INPUT, raise_error
  use asph_box, only: box_t, min_image
  use asph_particles, only: gas_t
  use asph_neighbours, only: pairs_t
  use asph_kernel, only: kernel_norm, kernel_w, kernel_w_grad_factor
  use asph_viscosity, only: viscosity_params_t, monaghan_pi
  use asph_domain, only: domain_t, sum_across, max_elementwise
  implicit none
  private
  public :: hydro_params_t, read_hydro_nml, write_hydro_nml, density_sum, force_sum, equation_of_state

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

  !> rho_i = sum_j m_j W_ij, self term included (eq. 2.3).
  subroutine density_sum(box, gas, pairs, dom)
    type(box_t), intent(in) :: box
    type(gas_t), intent(inout) :: gas
    type(pairs_t), intent(in) :: pairs
    type(domain_t), intent(in) :: dom
    integer :: k, i, j, d, ndim
    real(dp) :: dx(max_dim), r2, w, cnorm
    real(dp), allocatable :: norm_h(:), inv_h2(:)

    ndim = box%ndim
    cnorm = kernel_norm(ndim)
    allocate(norm_h(gas%n), inv_h2(gas%n))
    norm_h = cnorm/gas%h**ndim
    inv_h2 = 1.0_dp/gas%h**2
    gas%rho = 0.0_dp
    do k = 1, pairs%n
      i = pairs%i(k)
      j = pairs%j(k)
      call min_image(box, gas%x(:, i), gas%x(:, j), dx)
      r2 = 0.0_dp
      do d = 1, ndim
        r2 = r2 + dx(d)*dx(d)
      end do
      w = 0.5_dp*(kernel_w(r2, norm_h(i), inv_h2(i)) + kernel_w(r2, norm_h(j), inv_h2(j)))
      gas%rho(i) = gas%rho(i) + gas%m(j)*w
      gas%rho(j) = gas%rho(j) + gas%m(i)*w
    end do
    call sum_across(dom, gas%rho)
    gas%rho = gas%rho + gas%m*norm_h      ! self term W(0, h_i)
  end subroutine density_sum

  !> P = (gamma - 1) rho u and c = sqrt(gamma P / rho) for energies u.
  pure subroutine equation_of_state(p, rho, u, pres, cs)
    type(hydro_params_t), intent(in) :: p
    real(dp), intent(in) :: rho(:), u(:)
    real(dp), intent(out) :: pres(:), cs(:)
    pres = (p%gamma - 1.0_dp)*rho*u
    cs = sqrt(p%gamma*pres/rho)
  end subroutine equation_of_state

  !> Accelerations, du/dt, div v and the largest viscous mu of each particle (eq. 2.3, 2.5).
  !> `vel` is the velocity the forces see (the predicted full-step velocity in KDK), and
  !> gas%pres, gas%cs must hold the equation of state at the force time.
  subroutine force_sum(box, gas, pairs, dom, vel, viscous, vp)
    type(box_t), intent(in) :: box
    type(gas_t), intent(inout) :: gas
    type(pairs_t), intent(in) :: pairs
    type(domain_t), intent(in) :: dom
    real(dp), intent(in) :: vel(:, :)
    logical, intent(in) :: viscous
    type(viscosity_params_t), intent(in) :: vp
    integer :: k, i, j, d, ndim
    real(dp) :: dx(max_dim), dv(max_dim), r2, wi, wj, g, vdotx, vdotg, cnorm
    real(dp) :: pi_ij, mu, fi, fj, common
    real(dp), allocatable :: norm_h(:), inv_h2(:), p_rho2(:)

    ndim = box%ndim
    cnorm = kernel_norm(ndim)
    allocate(norm_h(gas%n), inv_h2(gas%n), p_rho2(gas%n))
    norm_h = cnorm/gas%h**ndim
    inv_h2 = 1.0_dp/gas%h**2
    p_rho2 = gas%pres/gas%rho**2
    gas%acc = 0.0_dp
    gas%dudt = 0.0_dp
    gas%divv = 0.0_dp
    gas%mu_max = 0.0_dp
    do k = 1, pairs%n
      i = pairs%i(k)
      j = pairs%j(k)
      call min_image(box, gas%x(:, i), gas%x(:, j), dx)
      r2 = 0.0_dp
      vdotx = 0.0_dp
      do d = 1, ndim
        dv(d) = vel(d, i) - vel(d, j)
        r2 = r2 + dx(d)*dx(d)
        vdotx = vdotx + dv(d)*dx(d)
      end do
      ! grad_i W_ij = g x_ij, the average of the two particles' kernels (eq. 2.2)
      wi = kernel_w(r2, norm_h(i), inv_h2(i))
      wj = kernel_w(r2, norm_h(j), inv_h2(j))
      g = 0.5_dp*(kernel_w_grad_factor(wi, inv_h2(i)) + kernel_w_grad_factor(wj, inv_h2(j)))
      if (g == 0.0_dp) cycle
      pi_ij = 0.0_dp
      if (viscous) then
        call monaghan_pi(vp, vdotx, r2, 0.5_dp*(gas%h(i) + gas%h(j)), 0.5_dp*(gas%cs(i) + gas%cs(j)), &
                         0.5_dp*(gas%rho(i) + gas%rho(j)), pi_ij, mu)
        gas%mu_max(i) = max(gas%mu_max(i), mu)
        gas%mu_max(j) = max(gas%mu_max(j), mu)
      end if
      common = (p_rho2(i) + p_rho2(j) + pi_ij)*g
      do d = 1, ndim
        gas%acc(d, i) = gas%acc(d, i) - gas%m(j)*common*dx(d)
        gas%acc(d, j) = gas%acc(d, j) + gas%m(i)*common*dx(d)
      end do
      vdotg = vdotx*g                    ! v_ij . grad_i W_ij, symmetric in i <-> j
      fi = p_rho2(i) + 0.5_dp*pi_ij
      fj = p_rho2(j) + 0.5_dp*pi_ij
      gas%dudt(i) = gas%dudt(i) + gas%m(j)*fi*vdotg
      gas%dudt(j) = gas%dudt(j) + gas%m(i)*fj*vdotg
      gas%divv(i) = gas%divv(i) - gas%m(j)*vdotg
      gas%divv(j) = gas%divv(j) - gas%m(i)*vdotg
    end do
    call sum_across(dom, gas%acc)
    call sum_across(dom, gas%dudt)
    call sum_across(dom, gas%divv)
    call max_elementwise(dom, gas%mu_max)
    gas%divv = gas%divv/gas%rho
  end subroutine force_sum

end module asph_hydro
