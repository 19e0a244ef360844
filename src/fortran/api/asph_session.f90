!> The one simulation a Python process drives through the f2py layer.
!>
!> Kept out of `asph_api` because f2py must not see derived types; only the API modules
!> touch it.  What Python reads back is every particle in the loaded order: once the run
!> has started the particles live on the ranks of their slabs, and reading them is a
!> gather (collective: every rank must ask).
module asph_session
  use asph_state, only: state_t
  use asph_particles, only: gas_t, dm_t
  use asph_exchange, only: gather_gas, gather_dm
  implicit none
  private
  public :: sim, session_gas, session_dm, session_counts, session_unshare

  type(state_t), save, target :: sim

contains

  !> All gas particles, in the loaded order.  Collective once the run has started.
  subroutine session_gas(g)
    type(gas_t), intent(inout) :: g
    if (sim%shared_out) then
      call gather_gas(sim%dom, sim%cfg%ndim, sim%gas, g)
    else
      g = sim%gas
    end if
  end subroutine session_gas

  !> All dark-matter particles, in the loaded order.  Collective once the run has started.
  subroutine session_dm(d)
    type(dm_t), intent(inout) :: d
    if (sim%shared_out) then
      call gather_dm(sim%dom, sim%cfg%ndim, sim%dm, d)
    else
      d = sim%dm
    end if
  end subroutine session_dm

  !> Before new particles are loaded into a started run: every rank gets the whole set
  !> back (as loaded), the pair list and halo are dropped, and the next evolve starts
  !> afresh.  Collective when the run has started.
  subroutine session_unshare()
    use asph_neighbours, only: pairs_t
    use asph_exchange, only: halo_t
    type(gas_t) :: g
    type(dm_t) :: d
    type(pairs_t) :: no_pairs
    type(halo_t) :: no_halo
    if (.not. sim%shared_out) return
    call session_gas(g)
    call session_dm(d)
    sim%gas = g
    sim%dm = d
    sim%pairs = no_pairs
    sim%halo = no_halo
    sim%shared_out = .false.
    sim%forces_ready = .false.
    sim%tl%open = .false.             ! time bins: a block in progress is abandoned
  end subroutine session_unshare

  !> Gas and dark-matter particles on all ranks.
  subroutine session_counts(ngas, ndm)
    integer, intent(out) :: ngas, ndm
    ngas = sim%gas%n
    ndm = sim%dm%n
    if (sim%shared_out) then
      ngas = sim%n_gas_total
      ndm = sim%n_dm_total
    end if
  end subroutine session_counts
end module asph_session
