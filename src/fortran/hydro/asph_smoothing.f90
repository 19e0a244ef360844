!> The smoothing length of standard SPH (namelist group `&smoothing`), PHYSICS.md §2.4:
!>
!>   'density':  h_i = h_factor (m_i / rho_i)^(1/D)              (h ∝ rho^(-1/D))
!>   'pseudo3d': h_i = h_factor (m_i / rho_bar)^(1/D) (rho_bar / rho_i)^(1/3)
!>                                                   (Paper I's 1D SPH, h ∝ rho^(-1/3))
!> Between density evaluations h is predicted from the continuity equation,
!> dh/dt = (h / D') div v with D' = D or 3.
module asph_smoothing
  use asph_kinds, only: dp, name_len, msg_len
  use asph_errors, only: ERR_INPUT, raise_error
  implicit none
  private
  public :: smoothing_params_t, read_smoothing_nml, write_smoothing_nml, h_from_density, &
            predict_h, h_exponent_dim

  !> The smallest h_factor accepted (the neighbour-number criterion in read_smoothing_nml).
  real(dp), parameter, public :: h_factor_min = 0.9_dp

  type :: smoothing_params_t
    real(dp) :: h_factor = 1.2_dp              !< h in units of the local spacing (m/rho)^(1/D)
    character(len=name_len) :: h_rule = 'density'  !< 'density' | 'pseudo3d'
  end type smoothing_params_t

contains

  subroutine read_smoothing_nml(unit, p, ndim, ierr)
    integer, intent(in) :: unit
    type(smoothing_params_t), intent(inout) :: p
    integer, intent(in) :: ndim
    integer, intent(out) :: ierr
    real(dp) :: h_factor
    character(len=name_len) :: h_rule
    integer :: ios
    character(len=msg_len) :: iom
    namelist /smoothing/ h_factor, h_rule
    h_factor = p%h_factor
    h_rule = p%h_rule
    ierr = 0
    rewind(unit)
    read(unit, nml=smoothing, iostat=ios, iomsg=iom)
    if (ios > 0) then
      call raise_error(ERR_INPUT, 'scene group &smoothing: '//trim(iom), ierr)
      return
    end if
    ! The Gaussian kernel needs h >= 0.9 particle spacings (N_2h = V_D (2 h_factor)^D >= 3.6,
    ! 10.2, 24.4 neighbours within 2h in 1D, 2D, 3D at the mean density): below it the
    ! density sum samples the lattice, Sod's errors grow to 2-4.5x (0.8), 4-18x (0.7) those
    ! of h_factor = 1.2, and at 0.5 no h satisfies the rule (docs/stability.md).
    if (.not. (h_factor >= h_factor_min .and. h_factor <= 4.0_dp)) then
      write(iom, '(a,es11.4e3,a,f4.2,a)') 'scene group &smoothing: h_factor = ', h_factor, ' must lie in [', &
        h_factor_min, ', 4]: below it the Gaussian kernel has too few neighbours (fewer than 3.6 / 10.2 / 24.4 '// &
        'within 2h in 1D / 2D / 3D) and the density sum samples the particle lattice (docs/stability.md)'
      call raise_error(ERR_INPUT, trim(iom), ierr)
      return
    end if
    h_rule = adjustl(h_rule)
    if (h_rule /= 'density' .and. h_rule /= 'pseudo3d') then
      call raise_error(ERR_INPUT, 'scene group &smoothing: h_rule must be ''density'' or ''pseudo3d''', ierr)
      return
    end if
    if (h_rule == 'pseudo3d' .and. ndim /= 1) then
      call raise_error(ERR_INPUT, 'scene group &smoothing: h_rule = ''pseudo3d'' is for ndim = 1 only', ierr)
      return
    end if
    p%h_factor = h_factor
    p%h_rule = h_rule
  end subroutine read_smoothing_nml

  subroutine write_smoothing_nml(unit, p)
    integer, intent(in) :: unit
    type(smoothing_params_t), intent(in) :: p
    real(dp) :: h_factor
    character(len=name_len) :: h_rule
    namelist /smoothing/ h_factor, h_rule
    h_factor = p%h_factor
    h_rule = p%h_rule
    write(unit, nml=smoothing)
  end subroutine write_smoothing_nml

  !> The exponent D' of h ∝ rho^(-1/D').
  integer pure function h_exponent_dim(p, ndim)
    type(smoothing_params_t), intent(in) :: p
    integer, intent(in) :: ndim
    h_exponent_dim = ndim
    if (p%h_rule == 'pseudo3d') h_exponent_dim = 3
  end function h_exponent_dim

  !> h from the summed density (eq. 2.4).
  pure subroutine h_from_density(p, ndim, m, rho, rho_bar, h)
    type(smoothing_params_t), intent(in) :: p
    integer, intent(in) :: ndim
    real(dp), intent(in) :: m(:), rho(:), rho_bar
    real(dp), intent(out) :: h(:)
    if (p%h_rule == 'pseudo3d') then
      h = p%h_factor*(m/rho_bar)**(1.0_dp/ndim)*(rho_bar/rho)**(1.0_dp/3.0_dp)
    else
      h = p%h_factor*(m/rho)**(1.0_dp/ndim)
    end if
  end subroutine h_from_density

  !> Continuity prediction over a step dt: h <- h exp(dt div v / D').
  pure subroutine predict_h(p, ndim, dt, divv, h)
    type(smoothing_params_t), intent(in) :: p
    integer, intent(in) :: ndim
    real(dp), intent(in) :: dt, divv(:)
    real(dp), intent(inout) :: h(:)
    h = h*exp(dt*divv/h_exponent_dim(p, ndim))
  end subroutine predict_h
end module asph_smoothing
