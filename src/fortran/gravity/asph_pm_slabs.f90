!> The PM's MPI side (PHYSICS.md §9.5): routing particles to the owners of the slab planes
!> their clouds touch and the partial accelerations back, the ghost planes of the potential,
!> and the 1D density sum.  Called by asph_pm.
module asph_pm_slabs
  use mpi_f08
  use asph_kinds, only: dp, i8
  use asph_pm_mesh
  use asph_pm_clouds, only: cell_of, cell_of_tsc
  implicit none
  private
  public :: sum_density, route_out, route_back, build_ghost_plan, exchange_ghosts, ensure_buffer

contains

  !> 1D: add the ranks' full-mesh densities.
  subroutine sum_density(pm)
    type(pm_t), intent(inout) :: pm
    integer :: e
    real(dp) :: t0
    t0 = MPI_Wtime()
    call MPI_Allreduce(MPI_IN_PLACE, pm%r, size(pm%r), MPI_DOUBLE_PRECISION, MPI_SUM, pm%comm, e)
    pm%seconds(PM_PH_COMM) = pm%seconds(PM_PH_COMM) + (MPI_Wtime() - t0)
  end subroutine sum_density

  !> Send each particle (x, m) to the owner(s) of the slab planes its cloud touches (CIC: i0,
  !> i0+1; TSC: i0-1, i0, i0+1 with i0 the nearest plane), each owner once, never to itself.
  !> On return (pm%rt_*): particles per rank sent and received, the local particle of each
  !> send slot, and the received particles rt_rbuf(1:ndim, :) (positions), rt_rbuf(ndim+1, :)
  !> (masses) that this rank deposits and interpolates.
  subroutine route_out(pm, x, m)
    type(pm_t), intent(inout) :: pm
    real(dp), intent(in) :: x(:, :), m(:)
    integer, allocatable :: pos(:)
    integer :: p, q, o, k0, k1, km, nv, nd, e, nsend, nrecv, np, me, nq
    real(dp) :: f, t0
    t0 = MPI_Wtime()
    nd = pm%ndim
    nv = nd + 1
    np = size(m)
    me = pm%rank
    if (.not. allocated(pm%rt_scnt)) allocate(pm%rt_scnt(0:pm%nranks - 1), pm%rt_rcnt(0:pm%nranks - 1), &
                                              pm%rt_sdsp(0:pm%nranks - 1), pm%rt_rdsp(0:pm%nranks - 1))
    if (allocated(pm%rt_dest)) then
      if (size(pm%rt_dest, 2) < np) deallocate(pm%rt_dest)
    end if
    if (.not. allocated(pm%rt_dest)) allocate(pm%rt_dest(3, grown(np)))
    nq = 2
    if (pm%tsc) nq = 3
    allocate(pos(0:pm%nranks - 1))
    associate (scnt => pm%rt_scnt, rcnt => pm%rt_rcnt, sdsp => pm%rt_sdsp, rdsp => pm%rt_rdsp, &
               dest => pm%rt_dest)
      scnt = 0
      if (pm%tsc) then
        do p = 1, np
          call cell_of_tsc(pm, x(nd, p), k0, f)
          km = k0 - 1
          if (km < 0) km = pm%n - 1
          k1 = k0 + 1
          if (k1 == pm%n) k1 = 0
          dest(1, p) = pm%owner(km)
          dest(2, p) = pm%owner(k0)
          dest(3, p) = pm%owner(k1)
          if (dest(3, p) == dest(1, p) .or. dest(3, p) == dest(2, p)) dest(3, p) = -1
          if (dest(2, p) == dest(1, p)) dest(2, p) = -1
          do q = 1, 3
            if (dest(q, p) == me) dest(q, p) = -1   ! handled in place by deposit/interpolate
            if (dest(q, p) >= 0) scnt(dest(q, p)) = scnt(dest(q, p)) + 1
          end do
        end do
      else
        do p = 1, np
          call cell_of(pm, x(nd, p), k0, f)
          k1 = k0 + 1
          if (k1 == pm%n) k1 = 0
          dest(1, p) = pm%owner(k0)
          dest(2, p) = pm%owner(k1)
          if (dest(2, p) == dest(1, p)) dest(2, p) = -1
          if (dest(1, p) == me) dest(1, p) = -1      ! handled in place by deposit/interpolate
          if (dest(2, p) == me) dest(2, p) = -1
          if (dest(1, p) >= 0) scnt(dest(1, p)) = scnt(dest(1, p)) + 1
          if (dest(2, p) >= 0) scnt(dest(2, p)) = scnt(dest(2, p)) + 1
        end do
      end if
      sdsp(0) = 0
      do o = 1, pm%nranks - 1
        sdsp(o) = sdsp(o - 1) + scnt(o - 1)
      end do
      nsend = sum(scnt)
      call MPI_Alltoall(scnt, 1, MPI_INTEGER, rcnt, 1, MPI_INTEGER, pm%comm, e)
      rdsp(0) = 0
      do o = 1, pm%nranks - 1
        rdsp(o) = rdsp(o - 1) + rcnt(o - 1)
      end do
      nrecv = sum(rcnt)
      if (allocated(pm%rt_sidx)) then
        if (size(pm%rt_sidx) < nsend) deallocate(pm%rt_sidx)
      end if
      if (.not. allocated(pm%rt_sidx)) allocate(pm%rt_sidx(grown(nsend)))
      call ensure_buffer(pm%rt_sbuf, nv, nsend)
      call ensure_buffer(pm%rt_rbuf, nv, nrecv)
      if (nsend > 0) then
        pos = sdsp
        do p = 1, np
          do q = 1, nq
            o = dest(q, p)
            if (o < 0) cycle
            pos(o) = pos(o) + 1
            pm%rt_sidx(pos(o)) = p
            pm%rt_sbuf(1:nd, pos(o)) = x(:, p)
            pm%rt_sbuf(nv, pos(o)) = m(p)
          end do
        end do
      end if
      call MPI_Alltoallv(pm%rt_sbuf, nv*scnt, nv*sdsp, MPI_DOUBLE_PRECISION, &
                         pm%rt_rbuf, nv*rcnt, nv*rdsp, MPI_DOUBLE_PRECISION, pm%comm, e)
    end associate
    pm%rt_nsend = nsend
    pm%rt_nrecv = nrecv
    pm%seconds(PM_PH_COMM) = pm%seconds(PM_PH_COMM) + (MPI_Wtime() - t0)
  end subroutine route_out

  !> Return the owners' partial (acc, pot) in rt_vbuf to the holders (into rt_sbuf, free
  !> by now) and add them to this rank's own partial sums (already in acc, pot).  Two
  !> partial sums of one particle (its cloud straddles two slabs) are added to the
  !> holder's zero or to each other: the result is the serial v0 + v1 bit for bit.
  subroutine route_back(pm, acc, pot)
    type(pm_t), intent(inout) :: pm
    real(dp), intent(inout) :: acc(:, :)
    real(dp), intent(inout), optional :: pot(:)
    integer :: q, p, nv, nd, e
    real(dp) :: t0
    t0 = MPI_Wtime()
    nd = pm%ndim
    nv = nd + 1
    call MPI_Alltoallv(pm%rt_vbuf, nv*pm%rt_rcnt, nv*pm%rt_rdsp, MPI_DOUBLE_PRECISION, &
                       pm%rt_sbuf, nv*pm%rt_scnt, nv*pm%rt_sdsp, MPI_DOUBLE_PRECISION, pm%comm, e)
    do q = 1, pm%rt_nsend
      p = pm%rt_sidx(q)
      acc(:, p) = acc(:, p) + pm%rt_sbuf(1:nd, q)
      if (present(pot)) pot(p) = pot(p) + pm%rt_sbuf(nv, q)
    end do
    pm%seconds(PM_PH_COMM) = pm%seconds(PM_PH_COMM) + (MPI_Wtime() - t0)
  end subroutine route_back

  !> buf(nv, >= n): kept if large enough, else reallocated with a quarter to spare.
  subroutine ensure_buffer(buf, nv, n)
    real(dp), allocatable, intent(inout) :: buf(:, :)
    integer, intent(in) :: nv, n
    if (allocated(buf)) then
      if (size(buf, 1) == nv .and. size(buf, 2) >= n) return
      deallocate(buf)
    end if
    allocate(buf(nv, grown(n)))
  end subroutine ensure_buffer

  integer pure function grown(n)
    integer, intent(in) :: n
    grown = max(1, n + n/4)
  end function grown

  !> Precompute which potential planes go where so that every rank with planes gets the ng
  !> planes below and above its slab (periodically), whoever owns them.
  subroutine build_ghost_plan(pm)
    type(pm_t), intent(inout) :: pm
    integer :: r, s, q, nsend, nrecv, nself, plane, g, slot, o
    integer :: need_g(4), need_slot(4), nneed

    allocate(pm%gs_cnt(0:pm%nranks - 1), pm%gs_dsp(0:pm%nranks - 1), &
             pm%gr_cnt(0:pm%nranks - 1), pm%gr_dsp(0:pm%nranks - 1))
    pm%gs_cnt = 0
    pm%gr_cnt = 0
    if (.not. pm%distributed) then
      pm%gs_dsp = 0
      pm%gr_dsp = 0
      allocate(pm%gs_plane(0), pm%gr_slot(0), pm%gc_src(0), pm%gc_dst(0))
      return
    end if
    plane = pm%nax(1)*pm%nax(2)
    ! count
    nsend = 0
    nrecv = 0
    nself = 0
    do r = 0, pm%nranks - 1
      call needed_planes(pm, r, need_g, need_slot, nneed)
      do q = 1, nneed
        o = pm%owner(need_g(q))
        if (r == pm%rank .and. o == pm%rank) then
          nself = nself + 1
        else if (r == pm%rank) then
          nrecv = nrecv + 1
        else if (o == pm%rank) then
          nsend = nsend + 1
        end if
      end do
    end do
    allocate(pm%gs_plane(nsend), pm%gr_slot(nrecv), pm%gc_src(nself), pm%gc_dst(nself))
    ! send list: for each destination in rank order, its needs in order, those I own
    nsend = 0
    do r = 0, pm%nranks - 1
      if (r == pm%rank) cycle
      call needed_planes(pm, r, need_g, need_slot, nneed)
      do q = 1, nneed
        if (pm%owner(need_g(q)) /= pm%rank) cycle
        nsend = nsend + 1
        pm%gs_plane(nsend) = need_g(q) - pm%start + 1
        pm%gs_cnt(r) = pm%gs_cnt(r) + plane
      end do
    end do
    ! receive list: for each source in rank order, my needs in order, those it owns
    call needed_planes(pm, pm%rank, need_g, need_slot, nneed)
    nrecv = 0
    nself = 0
    do s = 0, pm%nranks - 1
      do q = 1, nneed
        g = need_g(q)
        slot = need_slot(q)
        if (pm%owner(g) /= s) cycle
        if (s == pm%rank) then
          nself = nself + 1
          pm%gc_src(nself) = g - pm%start + 1
          pm%gc_dst(nself) = slot
        else
          nrecv = nrecv + 1
          pm%gr_slot(nrecv) = slot
          pm%gr_cnt(s) = pm%gr_cnt(s) + plane
        end if
      end do
    end do
    pm%gs_dsp(0) = 0
    pm%gr_dsp(0) = 0
    do r = 1, pm%nranks - 1
      pm%gs_dsp(r) = pm%gs_dsp(r - 1) + pm%gs_cnt(r - 1)
      pm%gr_dsp(r) = pm%gr_dsp(r - 1) + pm%gr_cnt(r - 1)
    end do
  end subroutine build_ghost_plan

  !> Ghost planes rank r needs: global plane and its slot in r's phi(:, :, 1-ng:nloc+ng).
  pure subroutine needed_planes(pm, r, need_g, need_slot, nneed)
    type(pm_t), intent(in) :: pm
    integer, intent(in) :: r
    integer, intent(out) :: need_g(4), need_slot(4), nneed
    integer :: o, nl, st
    nneed = 0
    need_g = 0
    need_slot = 0
    nl = pm%nloc_all(r)
    st = pm%start_all(r)
    if (nl == 0) return
    do o = -pm%ng, -1
      nneed = nneed + 1
      need_g(nneed) = modulo(st + o, pm%n)
      need_slot(nneed) = o + 1
    end do
    do o = 1, pm%ng
      nneed = nneed + 1
      need_g(nneed) = modulo(st + nl - 1 + o, pm%n)
      need_slot(nneed) = nl + o
    end do
  end subroutine needed_planes

  !> Fill the ghost planes of phi (local copies and one Alltoallv).
  subroutine exchange_ghosts(pm)
    type(pm_t), intent(inout) :: pm
    real(dp), allocatable :: sbuf(:, :, :), rbuf(:, :, :)
    integer :: q, e
    real(dp) :: t0
    if (.not. pm%distributed) return
    t0 = MPI_Wtime()
    do q = 1, size(pm%gc_src)
      pm%phi(:, :, pm%gc_dst(q)) = pm%phi(:, :, pm%gc_src(q))
    end do
    if (pm%nranks > 1) then
      allocate(sbuf(pm%nax(1), pm%nax(2), size(pm%gs_plane)), &
               rbuf(pm%nax(1), pm%nax(2), size(pm%gr_slot)))
      do q = 1, size(pm%gs_plane)
        sbuf(:, :, q) = pm%phi(:, :, pm%gs_plane(q))
      end do
      call MPI_Alltoallv(sbuf, pm%gs_cnt, pm%gs_dsp, MPI_DOUBLE_PRECISION, &
                         rbuf, pm%gr_cnt, pm%gr_dsp, MPI_DOUBLE_PRECISION, pm%comm, e)
      do q = 1, size(pm%gr_slot)
        pm%phi(:, :, pm%gr_slot(q)) = rbuf(:, :, q)
      end do
    end if
    pm%seconds(PM_PH_COMM) = pm%seconds(PM_PH_COMM) + (MPI_Wtime() - t0)
  end subroutine exchange_ghosts
end module asph_pm_slabs
