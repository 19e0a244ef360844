!> Artificial viscosity (namelist group `&viscosity`): the Monaghan (1992) pair term of
!> PHYSICS.md §2.5 (scalar h) and §3.2 (in eta space, for ASPH), the optional Balsara
!> shear limiter, and Paper I's shock-tracking switch (§4.1).
!>
!> Shock tracking: a particle's viscosity is on only while its kernel, carried by the
!> local velocity gradient, would turn inside out soon: J(t) = det(I + t sigma) has a
!> root in (0, T], T = switch_horizon * t_ref, t_ref the Hubble time 1/(d ln a/d tau)
!> with expansion, else switch_time (10 t_end when switch_time = 0, so that T = t_end at
!> the defaults: the kernel would invert within the run's duration).  A pair
!> about to cross within one step also fires it (the safety net of §4.1; switch_sound
!> widens the step to the kernel's sound-crossing time in hot gas, crossing_window).  It stays on
!> for switch_hold further steps.  A pair is viscous if either particle's switch is on.
!> Its viscous heat goes to the particles whose switch is on (heating = 'switched', the
!> default: a pre-shock particle next to a shocked one is decelerated but not heated, which
!> removes the thermal precursor ahead of the shock), or half to each ('shared', the
!> symmetric SPH form).  Momentum is untouched and total energy is conserved either way.
module asph_viscosity
  use asph_kinds, only: dp, msg_len
  use asph_errors, only: ERR_INPUT, raise_error
  use asph_matrix, only: determinant
  implicit none
  private
  public :: viscosity_params_t, read_viscosity_nml, write_viscosity_nml, monaghan_pi, &
            inverts_within, balsara_factor, crossing_window

  type :: viscosity_params_t
    real(dp) :: alpha = 1.0_dp          !< linear (bulk) coefficient
    real(dp) :: beta = 2.0_dp           !< quadratic (von Neumann-Richtmyer) coefficient
    real(dp) :: eps2 = 0.01_dp          !< eps^2: keeps mu finite for close pairs
    logical :: balsara = .false.        !< multiply Pi_ij by the mean Balsara factor of i and j
    real(dp) :: switch_horizon = 0.1_dp !< shock tracking: T = switch_horizon * t_ref
    real(dp) :: switch_time = 0.0_dp    !< shock tracking without expansion: t_ref (0: 10 t_end)
    integer :: switch_hold = 5          !< shock tracking: steps the switch stays on after firing
    real(dp) :: switch_sound = 0.0_dp   !< safety net: also pairs meeting within this many h/c (0: off)
    character(len=8) :: heating = 'switched'  !< shock tracking: a pair's viscous heat to 'switched' or 'shared'
  end type viscosity_params_t

contains

  subroutine read_viscosity_nml(unit, p, ierr)
    integer, intent(in) :: unit
    type(viscosity_params_t), intent(inout) :: p
    integer, intent(out) :: ierr
    real(dp) :: alpha, beta, eps2, switch_horizon, switch_time, switch_sound
    logical :: balsara
    integer :: switch_hold, ios
    character(len=8) :: heating
    character(len=msg_len) :: iom
    namelist /viscosity/ alpha, beta, eps2, balsara, switch_horizon, switch_time, switch_hold, switch_sound, &
                         heating
    alpha = p%alpha
    beta = p%beta
    eps2 = p%eps2
    balsara = p%balsara
    switch_horizon = p%switch_horizon
    switch_time = p%switch_time
    switch_hold = p%switch_hold
    switch_sound = p%switch_sound
    heating = p%heating
    ierr = 0
    rewind(unit)
    read(unit, nml=viscosity, iostat=ios, iomsg=iom)
    if (ios > 0) then
      call raise_error(ERR_INPUT, 'scene group &viscosity: '//trim(iom), ierr)
      return
    end if
    if (alpha < 0.0_dp .or. beta < 0.0_dp .or. .not. (eps2 > 0.0_dp)) then
      call raise_error(ERR_INPUT, 'scene group &viscosity: alpha and beta must be >= 0 and eps2 > 0', ierr)
      return
    end if
    if (.not. (switch_horizon > 0.0_dp) .or. switch_time < 0.0_dp .or. switch_hold < 0 .or. &
        .not. (switch_sound >= 0.0_dp)) then
      call raise_error(ERR_INPUT, 'scene group &viscosity: switch_horizon must be > 0, switch_time >= 0, '// &
                       'switch_hold >= 0, switch_sound >= 0', ierr)
      return
    end if
    if (heating /= 'switched' .and. heating /= 'shared') then
      call raise_error(ERR_INPUT, 'scene group &viscosity: heating must be ''switched'' or ''shared''', ierr)
      return
    end if
    p = viscosity_params_t(alpha, beta, eps2, balsara, switch_horizon, switch_time, switch_hold, switch_sound, &
                           heating)
  end subroutine read_viscosity_nml

  subroutine write_viscosity_nml(unit, p)
    integer, intent(in) :: unit
    type(viscosity_params_t), intent(in) :: p
    real(dp) :: alpha, beta, eps2, switch_horizon, switch_time, switch_sound
    logical :: balsara
    integer :: switch_hold
    character(len=8) :: heating
    namelist /viscosity/ alpha, beta, eps2, balsara, switch_horizon, switch_time, switch_hold, switch_sound, &
                         heating
    alpha = p%alpha
    beta = p%beta
    eps2 = p%eps2
    balsara = p%balsara
    switch_horizon = p%switch_horizon
    switch_time = p%switch_time
    switch_hold = p%switch_hold
    switch_sound = p%switch_sound
    heating = p%heating
    write(unit, nml=viscosity)
  end subroutine write_viscosity_nml

  !> Monaghan's Pi_ij for an approaching pair (eq. 2.5) from its mu; zero otherwise.
  !> SPH: mu = h_ij (v_ij . x_ij) / (r^2 + eps^2 h_ij^2); ASPH: the mean over i and j of
  !> (v_ij . eta) / (|eta|^2 + eps^2), eta = G x_ij (eq. 3.2).  Returns |mu| for Courant.
  pure subroutine monaghan_pi(p, mu_signed, c_ij, rho_ij, pi_ij, mu)
    type(viscosity_params_t), intent(in) :: p
    real(dp), intent(in) :: mu_signed, c_ij, rho_ij
    real(dp), intent(out) :: pi_ij, mu
    if (mu_signed < 0.0_dp) then
      pi_ij = (-p%alpha*c_ij*mu_signed + p%beta*mu_signed*mu_signed)/rho_ij
      mu = -mu_signed
    else
      mu = 0.0_dp
      pi_ij = 0.0_dp
    end if
  end subroutine monaghan_pi

  !> Does J(t) = det(I + t sigma) reach zero for some t in (0, horizon]?  J(0) = 1, so
  !> it does iff its minimum over (0, horizon] is <= 0: J at the end point and at the
  !> interior roots of J'(t) (J is at most cubic).  Rotation, shear and expansion never
  !> fire; uniaxial compression at rate lambda fires for horizon >= 1/lambda.
  pure logical function inverts_within(ndim, sigma, horizon) result(fires)
    integer, intent(in) :: ndim
    real(dp), intent(in) :: sigma(ndim, ndim), horizon
    real(dp) :: c1, c2, c3, disc, t, roots(2)
    integer :: k
    c1 = 0.0_dp
    do k = 1, ndim
      c1 = c1 + sigma(k, k)
    end do
    c2 = 0.0_dp
    c3 = 0.0_dp
    if (ndim >= 2) c2 = sigma(1, 1)*sigma(2, 2) - sigma(1, 2)*sigma(2, 1)
    if (ndim == 3) then
      c2 = c2 + sigma(1, 1)*sigma(3, 3) - sigma(1, 3)*sigma(3, 1) + sigma(2, 2)*sigma(3, 3) - sigma(2, 3)*sigma(3, 2)
      c3 = determinant(3, sigma)
    end if
    fires = jay(horizon) <= 0.0_dp
    if (fires) return
    ! interior extrema: J'(t) = c1 + 2 c2 t + 3 c3 t^2 = 0
    roots = -1.0_dp
    if (c3 /= 0.0_dp) then
      disc = 4.0_dp*c2*c2 - 12.0_dp*c3*c1
      if (disc >= 0.0_dp) then
        roots(1) = (-2.0_dp*c2 + sqrt(disc))/(6.0_dp*c3)
        roots(2) = (-2.0_dp*c2 - sqrt(disc))/(6.0_dp*c3)
      end if
    else if (c2 /= 0.0_dp) then
      roots(1) = -c1/(2.0_dp*c2)
    end if
    do k = 1, 2
      t = roots(k)
      if (t > 0.0_dp .and. t < horizon) fires = fires .or. jay(t) <= 0.0_dp
    end do

  contains

    pure real(dp) function jay(t)
      real(dp), intent(in) :: t
      jay = 1.0_dp + t*(c1 + t*(c2 + t*c3))
    end function jay
  end function inverts_within

  !> The safety net's window for a converging pair (PHYSICS.md §4.1, extended): a pair
  !> that would close its separation within it fires the switch.  Paper I's window is one
  !> step; a particle that takes many steps per sound-crossing of its kernel (a global step
  !> set by denser gas, or hot gas oscillating after a shock) never sees a neighbour coming
  !> within one, and the two pass through each other unviscous.  So a particle whose kernel
  !> sound-crossing time h/c is shorter than the switch's horizon widens it to
  !> sound_factor h/c (pressure cannot part a pair closing faster than that); cold gas
  !> (h/c beyond the horizon, where Paper I's switch keeps the infall free of viscosity)
  !> keeps the one step.  A pair takes the wider window of its two particles.
  pure real(dp) function crossing_window(step, h, cs, sound_factor, horizon) result(t)
    real(dp), intent(in) :: step, h, cs, sound_factor, horizon
    t = step
    if (cs*horizon > h) t = max(step, sound_factor*h/cs)
  end function crossing_window

  !> Balsara (1995): |div v| / (|div v| + |curl v| + 1e-4 c/h), from the velocity gradient.
  pure real(dp) function balsara_factor(ndim, sigma, cs, h) result(f)
    integer, intent(in) :: ndim
    real(dp), intent(in) :: sigma(ndim, ndim), cs, h
    real(dp) :: div, curl
    integer :: k
    div = 0.0_dp
    do k = 1, ndim
      div = div + sigma(k, k)
    end do
    select case (ndim)
    case (1)
      curl = 0.0_dp
    case (2)
      curl = abs(sigma(2, 1) - sigma(1, 2))
    case default
      curl = sqrt((sigma(3, 2) - sigma(2, 3))**2 + (sigma(1, 3) - sigma(3, 1))**2 + (sigma(2, 1) - sigma(1, 2))**2)
    end select
    f = abs(div)/(abs(div) + curl + 1e-4_dp*cs/h)
  end function balsara_factor
end module asph_viscosity
