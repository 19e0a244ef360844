!> Moving particles between the ranks of the slab decomposition (asph_domain):
!>
!> * migration: a rank's particles that left its slab go to the rank that owns them
!>   (MPI_Alltoallv of whole particle records); the arrivals and the stayers are then put in
!>   cell order (slab axis slowest), which the PM's CIC loops and the pair sums like, and
!>   which makes a rank's particle order a function of its particle set alone;
!> * the halo: copies of the particles another rank's pairs need (within the larger of the
!>   two search radii of its slab, along the slab axis only), appended after that rank's own
!>   particles, refreshed with their owners' current values whenever the pair sums need them;
!> * gathering: every particle on every rank, in the loaded order (`seq`), for snapshots,
!>   the Python driver and diagnostics.
!>
!> A record is one particle's every allocated field packed into real(dp) words (integers
!> as reals, integer(i8) by bit copy with transfer), in the order of asph_particles' field
!> table, so what is moved is exactly what the physics allocated.
module asph_exchange
  use mpi_f08
  use asph_kinds, only: dp, i8
  use asph_domain, only: domain_t, owner_of, slab_distance, max_across
  use asph_particles, only: gas_t, dm_t, resize_gas, resize_dm, allocate_gas_like, allocate_dm_like, &
                            gas_fields, dm_fields, field_view_t, gas_view, dm_view, field_index
  use asph_sort, only: sort_by_keys
  implicit none
  private
  public :: halo_t, migrate_gas, migrate_dm, build_halo, refresh_halo, gather_gas, gather_dm, &
            keep_owned_gas, keep_owned_dm, dm_outside_slab, refresh_halo_ints

  !> Which of this rank's particles go to which rank as halo copies, and where the copies
  !> from the other ranks land (in doubles: counts and displacements times the record size).
  type :: halo_t
    integer, allocatable :: send_idx(:)            !< own particles to send, grouped by rank
    integer, allocatable :: scnt(:), sdsp(:)       !< (0:nranks-1) particles sent to each rank
    integer, allocatable :: rcnt(:), rdsp(:)       !< (0:nranks-1) copies received from each
    integer :: nsend = 0, nrecv = 0
  end type halo_t

  !> Dark matter migrates when more than this fraction of some rank's own lies outside its
  !> slab (or any of it, on a rank holding fewer than dm_stray_min particles).
  real(dp), parameter :: dm_stray_fraction = 0.01_dp
  integer, parameter :: dm_stray_min = 1000
  !> Where each allocated field sits in a record (views of the store's arrays: made again
  !> after the store is resized).
  type :: record_layout_t
    type(field_view_t), allocatable :: views(:)
    integer, allocatable :: off(:)           !< words before the field (-1: not allocated)
    integer :: words = 0                     !< words of a record
    integer :: x0 = 0                        !< the word where the position starts
  end type record_layout_t

contains

  ! ------------------------------------------------------------------ records

  !> The words of a record: every allocated field of the store (asph_particles' table), in
  !> the table's order; reals as they are, integers as reals (exact), integer(i8) by bit copy.
  subroutine gas_layout(gas, lay)
    type(gas_t), intent(inout), target :: gas
    type(record_layout_t), intent(out) :: lay
    integer :: k
    allocate(lay%views(size(gas_fields)), lay%off(size(gas_fields)))
    do k = 1, size(gas_fields)
      lay%views(k) = gas_view(gas, k)
    end do
    call place_words(lay, field_index(gas_fields, 'x'))
  end subroutine gas_layout

  subroutine dm_layout(dm, lay)
    type(dm_t), intent(inout), target :: dm
    type(record_layout_t), intent(out) :: lay
    integer :: k
    allocate(lay%views(size(dm_fields)), lay%off(size(dm_fields)))
    do k = 1, size(dm_fields)
      lay%views(k) = dm_view(dm, k)
    end do
    call place_words(lay, field_index(dm_fields, 'x'))
  end subroutine dm_layout

  !> Each allocated field's offset in the record; seq (the table's first row) is word 1.
  subroutine place_words(lay, kx)
    type(record_layout_t), intent(inout) :: lay
    integer, intent(in) :: kx
    integer :: k
    lay%words = 0
    lay%off = -1
    do k = 1, size(lay%views)
      if (view_words(lay%views(k)) == 0) cycle
      lay%off(k) = lay%words
      lay%words = lay%words + view_words(lay%views(k))
    end do
    lay%x0 = lay%off(kx) + 1
  end subroutine place_words

  pure integer function view_words(v) result(w)
    type(field_view_t), intent(in) :: v
    w = 0
    if (associated(v%r)) w = size(v%r, 1)
    if (associated(v%i)) w = size(v%i, 1)
    if (associated(v%l)) w = size(v%l, 1)
  end function view_words

  !> rec(:, k) = the record of particle idx(k).
  subroutine pack_records(lay, idx, rec)
    type(record_layout_t), intent(in) :: lay
    integer, intent(in) :: idx(:)
    real(dp), intent(out) :: rec(:, :)
    integer :: f, k, w, o
    do f = 1, size(lay%views)
      o = lay%off(f)
      if (o < 0) cycle
      associate (v => lay%views(f))
        if (associated(v%r)) then
          do k = 1, size(idx)
            rec(o + 1:o + size(v%r, 1), k) = v%r(:, idx(k))
          end do
        else if (associated(v%i)) then
          do k = 1, size(idx)
            rec(o + 1:o + size(v%i, 1), k) = real(v%i(:, idx(k)), dp)
          end do
        else
          do k = 1, size(idx)
            do w = 1, size(v%l, 1)
              rec(o + w, k) = transfer(v%l(w, idx(k)), 1.0_dp)
            end do
          end do
        end if
      end associate
    end do
  end subroutine pack_records

  !> Particle dest(k) takes the record rec(:, k).
  subroutine unpack_records(lay, dest, rec)
    type(record_layout_t), intent(in) :: lay
    integer, intent(in) :: dest(:)
    real(dp), intent(in) :: rec(:, :)
    type(field_view_t) :: v                  ! a copy of the view: its pointers write the store
    integer :: f, k, w, o
    do f = 1, size(lay%views)
      o = lay%off(f)
      if (o < 0) cycle
      v = lay%views(f)
      if (associated(v%r)) then
        do k = 1, size(dest)
          v%r(:, dest(k)) = rec(o + 1:o + size(v%r, 1), k)
        end do
      else if (associated(v%i)) then
        do k = 1, size(dest)
          v%i(:, dest(k)) = nint(rec(o + 1:o + size(v%i, 1), k))
        end do
      else
        do k = 1, size(dest)
          do w = 1, size(v%l, 1)
            v%l(w, dest(k)) = transfer(rec(o + w, k), 1_i8)
          end do
        end do
      end if
    end do
  end subroutine unpack_records

  pure function count_up(n) result(idx)
    integer, intent(in) :: n
    integer :: idx(n), i
    idx = [(i, i = 1, n)]
  end function count_up

  ! ------------------------------------------------------------------ migration

  !> Every rank keeps its own particles, each in cell order; the halo is dropped.  `nb`:
  !> cells per axis of the ordering (the PM mesh when there is one).  Collective.
  subroutine migrate_gas(dom, nd, box_size, nb, gas)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd, nb
    real(dp), intent(in) :: box_size(:)
    type(gas_t), intent(inout), target :: gas
    real(dp), allocatable :: sbuf(:, :), rbuf(:, :)
    integer, allocatable :: dest(:), order(:)
    type(record_layout_t) :: lay
    integer :: nrecv, i
    allocate(dest(gas%n))
    do i = 1, gas%n
      dest(i) = owner_of(dom, gas%x(dom%axis, i))
    end do
    call gas_layout(gas, lay)
    allocate(sbuf(lay%words, gas%n))
    call pack_records(lay, count_up(gas%n), sbuf)
    call route_records(dom, sbuf, dest, rbuf)
    nrecv = size(rbuf, 2)
    call cell_order(rbuf, lay%x0, nd, box_size, nb, order)
    call resize_gas(gas, nrecv, 0)
    call gas_layout(gas, lay)
    call unpack_records(lay, count_up(nrecv), rbuf(:, order))
  end subroutine migrate_gas

  subroutine migrate_dm(dom, nd, box_size, nb, dm)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd, nb
    real(dp), intent(in) :: box_size(:)
    type(dm_t), intent(inout), target :: dm
    real(dp), allocatable :: sbuf(:, :), rbuf(:, :)
    integer, allocatable :: dest(:), order(:)
    type(record_layout_t) :: lay
    integer :: nrecv, i
    allocate(dest(dm%n))
    do i = 1, dm%n
      dest(i) = owner_of(dom, dm%x(dom%axis, i))
    end do
    call dm_layout(dm, lay)
    allocate(sbuf(lay%words, dm%n))
    call pack_records(lay, count_up(dm%n), sbuf)
    call route_records(dom, sbuf, dest, rbuf)
    nrecv = size(rbuf, 2)
    call cell_order(rbuf, lay%x0, nd, box_size, nb, order)
    call resize_dm(dm, nrecv)
    call dm_layout(dm, lay)
    call unpack_records(lay, count_up(nrecv), rbuf(:, order))
  end subroutine migrate_dm

  !> Does some rank hold enough dark matter outside its slab to be worth a migration (more
  !> than dm_stray_fraction of its own)?  The PM routes each cloud to the owners of its
  !> planes whoever holds the particle (asph_pm), so a stray particle costs a few words of
  !> routing, while migrate_dm repacks and re-sorts all of a rank's dark matter: with a
  !> strict "any particle outside", the 2D HDM run (245,760 DM) migrated at every step on
  !> two ranks (the integrate phase 6x one rank's).  Collective.
  logical function dm_outside_slab(dom, dm) result(any_out)
    type(domain_t), intent(in) :: dom
    type(dm_t), intent(in) :: dm
    integer :: i, outside
    real(dp) :: mine, worst
    any_out = .false.
    if (dom%nranks == 1) return            ! one slab: the whole box
    outside = 0
    do i = 1, dm%n
      if (owner_of(dom, dm%x(dom%axis, i)) /= dom%rank) outside = outside + 1
    end do
    mine = real(outside, dp)/real(max(1, dm%n), dp)
    if (outside > 0 .and. dm%n < dm_stray_min) mine = 1.0_dp   ! a few particles: keep them home
    worst = max_across(dom, mine)
    any_out = worst > dm_stray_fraction
  end function dm_outside_slab

  !> Loaded on every rank alike: keep the particles of this rank's slab.  Local.
  subroutine keep_owned_gas(dom, nd, gas)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd
    type(gas_t), intent(inout), target :: gas
    real(dp), allocatable :: rec(:, :)
    integer, allocatable :: mine(:)
    type(record_layout_t) :: lay
    integer :: i
    if (dom%nranks == 1) return
    mine = pack([(i, i = 1, gas%n)], [(owner_of(dom, gas%x(dom%axis, i)) == dom%rank, i = 1, gas%n)])
    call gas_layout(gas, lay)
    allocate(rec(lay%words, size(mine)))
    call pack_records(lay, mine, rec)
    call resize_gas(gas, size(mine), 0)
    call gas_layout(gas, lay)
    call unpack_records(lay, count_up(size(mine)), rec)
  end subroutine keep_owned_gas

  subroutine keep_owned_dm(dom, nd, dm)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd
    type(dm_t), intent(inout), target :: dm
    real(dp), allocatable :: rec(:, :)
    integer, allocatable :: mine(:)
    type(record_layout_t) :: lay
    integer :: i
    if (dom%nranks == 1) return
    mine = pack([(i, i = 1, dm%n)], [(owner_of(dom, dm%x(dom%axis, i)) == dom%rank, i = 1, dm%n)])
    call dm_layout(dm, lay)
    allocate(rec(lay%words, size(mine)))
    call pack_records(lay, mine, rec)
    call resize_dm(dm, size(mine))
    call dm_layout(dm, lay)
    call unpack_records(lay, count_up(size(mine)), rec)
  end subroutine keep_owned_dm

  !> Send record sbuf(:, i) to rank dest(i); rbuf: what arrives, by source rank in order.
  subroutine route_records(dom, sbuf, dest, rbuf)
    type(domain_t), intent(in) :: dom
    real(dp), intent(in) :: sbuf(:, :)
    integer, intent(in) :: dest(:)
    real(dp), allocatable, intent(out) :: rbuf(:, :)
    real(dp), allocatable :: sorted(:, :)
    integer, allocatable :: scnt(:), sdsp(:), rcnt(:), rdsp(:), fill(:)
    integer :: nrec, n, i, q, e, k
    nrec = size(sbuf, 1)
    n = size(sbuf, 2)
    if (dom%nranks == 1) then
      rbuf = sbuf
      return
    end if
    allocate(scnt(0:dom%nranks - 1), sdsp(0:dom%nranks - 1), rcnt(0:dom%nranks - 1), &
             rdsp(0:dom%nranks - 1), fill(0:dom%nranks - 1))
    scnt = 0
    do i = 1, n
      scnt(dest(i)) = scnt(dest(i)) + 1
    end do
    call displacements(scnt, sdsp)
    allocate(sorted(nrec, n))
    fill = 0
    do i = 1, n                          ! grouped by destination, in their present order
      q = dest(i)
      k = sdsp(q) + fill(q) + 1
      sorted(:, k) = sbuf(:, i)
      fill(q) = fill(q) + 1
    end do
    call MPI_Alltoall(scnt, 1, MPI_INTEGER, rcnt, 1, MPI_INTEGER, dom%comm, e)
    call displacements(rcnt, rdsp)
    allocate(rbuf(nrec, sum(rcnt)))
    call MPI_Alltoallv(sorted, nrec*scnt, nrec*sdsp, MPI_DOUBLE_PRECISION, &
                       rbuf, nrec*rcnt, nrec*rdsp, MPI_DOUBLE_PRECISION, dom%comm, e)
  end subroutine route_records

  pure subroutine displacements(cnt, dsp)
    integer, intent(in) :: cnt(0:)
    integer, intent(out) :: dsp(0:)
    integer :: q
    dsp(0) = 0
    do q = 1, size(cnt) - 1
      dsp(q) = dsp(q - 1) + cnt(q - 1)
    end do
  end subroutine displacements

  !> The order of the records by their cell on an nb^nd grid (slab axis slowest, the first
  !> axis fastest, as a mesh is stored), ties by seq (word 1): a function of the set alone.
  !> `x0`: the word where the position starts.
  subroutine cell_order(rec, x0, nd, box_size, nb, order)
    real(dp), intent(in) :: rec(:, :), box_size(:)
    integer, intent(in) :: x0, nd, nb
    integer, allocatable, intent(out) :: order(:)
    integer(i8), allocatable :: key(:), seq(:)
    integer :: n, i, d, c
    n = size(rec, 2)
    allocate(key(n), seq(n), order(n))
    do i = 1, n
      key(i) = 0
      do d = nd, 1, -1              ! axis nd (the slab axis) slowest
        c = min(max(int(rec(x0 + d - 1, i)/box_size(d)*nb), 0), nb - 1)
        key(i) = key(i)*nb + c
      end do
      seq(i) = transfer(rec(1, i), 1_i8)
      order(i) = i
    end do
    call sort_by_keys(key, seq, order)
  end subroutine cell_order

  ! ------------------------------------------------------------------ halo

  !> After migrate_gas: send a copy of own particle p to rank q when a pair (p, j), j on q,
  !> |x_p - x_j| < max(r_p, r_j), is possible (r the search radii): when p lies within r_p
  !> of q's slab, or within the reach past one of q's edges of q's own particles, E_lo(q) =
  !> max_j (r_j - (x_j - lo_q)) below its lower edge, E_hi(q) = max_j (r_j - (hi_q - x_j))
  !> above its upper one (the separation along the slab axis through an edge is the sum of
  !> the two distances to it).  Only the particles near an edge widen the halo: a void's
  !> large radius in the middle of a slab does not (with the largest radius of q as the
  !> reach, the halo of the clustered 2D HDM universe was the whole other slab).  Each
  !> particle goes at most once to each rank; distances through the periodic boundary
  !> count.  Collective.
  subroutine build_halo(dom, nd, radius, gas, halo)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd
    real(dp), intent(in) :: radius(:)      !< search radii of the own particles
    type(gas_t), intent(inout) :: gas
    type(halo_t), intent(inout) :: halo
    integer :: q, i, k, e, a
    integer, allocatable :: idx(:)
    real(dp), allocatable :: reach(:, :)
    real(dp) :: mine(2), lo, hi, xa, below, above
    if (allocated(halo%send_idx)) deallocate(halo%send_idx, halo%scnt, halo%sdsp, halo%rcnt, halo%rdsp)
    allocate(halo%scnt(0:dom%nranks - 1), halo%sdsp(0:dom%nranks - 1), halo%rcnt(0:dom%nranks - 1), &
             halo%rdsp(0:dom%nranks - 1), reach(2, 0:dom%nranks - 1))
    a = dom%axis
    lo = dom%edges(dom%rank)
    hi = dom%edges(dom%rank + 1)
    mine = 0.0_dp                          ! (E_lo, E_hi) of this rank's own particles
    do i = 1, gas%n
      mine(1) = max(mine(1), radius(i) - (gas%x(a, i) - lo))
      mine(2) = max(mine(2), radius(i) - (hi - gas%x(a, i)))
    end do
    reach(:, dom%rank) = mine
    if (dom%nranks > 1) call MPI_Allgather(mine, 2, MPI_DOUBLE_PRECISION, reach, 2, MPI_DOUBLE_PRECISION, &
                                           dom%comm, e)
    halo%scnt = 0
    allocate(idx(max(1, gas%n*(dom%nranks - 1))))
    k = 0
    do q = 0, dom%nranks - 1
      if (q == dom%rank .or. .not. (dom%edges(q + 1) > dom%edges(q))) cycle   ! self, empty slabs
      do i = 1, gas%n
        xa = gas%x(a, i)
        below = edge_gap(dom%edges(q) - xa)       ! up from p to q's lower edge
        above = edge_gap(xa - dom%edges(q + 1))   ! down from p to q's upper edge
        if (slab_distance(dom, q, xa) < radius(i) .or. below < reach(1, q) .or. above < reach(2, q)) then
          k = k + 1
          idx(k) = i
          halo%scnt(q) = halo%scnt(q) + 1
        end if
      end do
    end do
    halo%send_idx = idx(1:k)
    halo%nsend = k
    call displacements(halo%scnt, halo%sdsp)
    if (dom%nranks > 1) then
      call MPI_Alltoall(halo%scnt, 1, MPI_INTEGER, halo%rcnt, 1, MPI_INTEGER, dom%comm, e)
    else
      halo%rcnt = 0
    end if
    call displacements(halo%rcnt, halo%rdsp)
    halo%nrecv = sum(halo%rcnt)
    call resize_gas(gas, gas%n, halo%nrecv)
    call refresh_halo(dom, nd, gas, halo)
  contains
    !> The distance d along the axis to an edge that lies d ahead (d >= 0), through the
    !> periodic boundary when there is one; no such way between walls: huge.
    pure real(dp) function edge_gap(d)
      real(dp), intent(in) :: d
      if (dom%periodic) then
        edge_gap = modulo(d, dom%length)
      else if (d >= 0.0_dp) then
        edge_gap = d
      else
        edge_gap = huge(1.0_dp)
      end if
    end function edge_gap
  end subroutine build_halo

  !> The halo copies take their owners' present values.  Collective.
  subroutine refresh_halo(dom, nd, gas, halo)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd
    type(gas_t), intent(inout), target :: gas
    type(halo_t), intent(in) :: halo
    real(dp), allocatable :: sbuf(:, :), rbuf(:, :)
    type(record_layout_t) :: lay
    integer :: nrec, k, e
    if (dom%nranks == 1 .or. .not. allocated(halo%scnt)) return
    call gas_layout(gas, lay)
    nrec = lay%words
    allocate(sbuf(nrec, halo%nsend), rbuf(nrec, halo%nrecv))
    call pack_records(lay, halo%send_idx(1:halo%nsend), sbuf)
    call MPI_Alltoallv(sbuf, nrec*halo%scnt, nrec*halo%sdsp, MPI_DOUBLE_PRECISION, &
                       rbuf, nrec*halo%rcnt, nrec*halo%rdsp, MPI_DOUBLE_PRECISION, dom%comm, e)
    call unpack_records(lay, [(gas%n + k, k = 1, halo%nrecv)], rbuf)
  end subroutine refresh_halo

  !> The halo copies' entries of a per-particle integer (1..n own, n+1.. halo) take their
  !> owners' values: a light refresh of one quantity (the time bins).  Collective.
  subroutine refresh_halo_ints(dom, n, halo, a)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: n
    type(halo_t), intent(in) :: halo
    integer, intent(inout) :: a(:)
    integer, allocatable :: sbuf(:), rbuf(:)
    integer :: e
    if (dom%nranks == 1 .or. .not. allocated(halo%scnt)) return
    allocate(rbuf(halo%nrecv))
    sbuf = a(halo%send_idx(1:halo%nsend))
    call MPI_Alltoallv(sbuf, halo%scnt, halo%sdsp, MPI_INTEGER, rbuf, halo%rcnt, halo%rdsp, MPI_INTEGER, &
                       dom%comm, e)
    a(n + 1:n + halo%nrecv) = rbuf
  end subroutine refresh_halo_ints

  ! ------------------------------------------------------------------ gathering

  !> Every rank's own gas, on every rank, in the loaded order (all%seq = 1..N).  Collective.
  subroutine gather_gas(dom, nd, gas, all)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd
    type(gas_t), intent(inout), target :: gas
    type(gas_t), intent(inout), target :: all
    real(dp), allocatable :: sbuf(:, :), rbuf(:, :)
    type(record_layout_t) :: lay
    integer :: i
    call gas_layout(gas, lay)
    allocate(sbuf(lay%words, gas%n))
    call pack_records(lay, count_up(gas%n), sbuf)
    call gather_records(dom, sbuf, rbuf)
    call allocate_gas_like(all, gas, nd, size(rbuf, 2))
    call gas_layout(all, lay)
    call unpack_records(lay, [(int(transfer(rbuf(1, i), 1_i8)), i = 1, size(rbuf, 2))], rbuf)   ! seq: word 1
  end subroutine gather_gas

  subroutine gather_dm(dom, nd, dm, all)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd
    type(dm_t), intent(inout), target :: dm
    type(dm_t), intent(inout), target :: all
    real(dp), allocatable :: sbuf(:, :), rbuf(:, :)
    type(record_layout_t) :: lay
    integer :: i
    call dm_layout(dm, lay)
    allocate(sbuf(lay%words, dm%n))
    call pack_records(lay, count_up(dm%n), sbuf)
    call gather_records(dom, sbuf, rbuf)
    call allocate_dm_like(all, dm, nd, size(rbuf, 2))
    call dm_layout(all, lay)
    call unpack_records(lay, [(int(transfer(rbuf(1, i), 1_i8)), i = 1, size(rbuf, 2))], rbuf)   ! seq: word 1
  end subroutine gather_dm

  subroutine gather_records(dom, sbuf, rbuf)
    type(domain_t), intent(in) :: dom
    real(dp), intent(in) :: sbuf(:, :)
    real(dp), allocatable, intent(out) :: rbuf(:, :)
    integer, allocatable :: cnt(:), dsp(:)
    integer :: nrec, e
    nrec = size(sbuf, 1)
    if (dom%nranks == 1) then
      rbuf = sbuf
      return
    end if
    allocate(cnt(0:dom%nranks - 1), dsp(0:dom%nranks - 1))
    call MPI_Allgather(size(sbuf, 2), 1, MPI_INTEGER, cnt, 1, MPI_INTEGER, dom%comm, e)
    call displacements(cnt, dsp)
    allocate(rbuf(nrec, sum(cnt)))
    call MPI_Allgatherv(sbuf, nrec*size(sbuf, 2), MPI_DOUBLE_PRECISION, rbuf, nrec*cnt, nrec*dsp, &
                        MPI_DOUBLE_PRECISION, dom%comm, e)
  end subroutine gather_records
end module asph_exchange
