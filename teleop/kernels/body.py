"""The state message body a site sends each exchange tick, and what a control law gets of the link.

    body (BODY_WIDTH,)      [pos (2), rate (2), wave (2), force (2), energy]
        pos, rate   leader: q_m, q̇_m; follower: z_s, ż_s (the paper's exchanged states)
        wave        the scheme's wave variable (wave variables: u_m from the leader, v_s from the
                    follower; zeros for schemes without)
        force       the follower's force at its channel port (its law's f_ch, N and N m); zeros
                    from the leader
        energy      the sender's cumulative energy into the channel at its port [J] (the
                    two-port passivity observer's sample, Ryu et al. 2010)
    remote (REMOTE_WIDTH,)  the body as the law gets it (pos and rate through the link supervisor),
                    then OBSERVED: the channel energy observed at this site [J] at the tick start

teleop/net/wire.py carries the same fields (its STATE_FIELDS pos, vel, wave, force, energy).
"""

# Its constants are compiled into the kernels: teleop.kernels.cache hashes this file with theirs.

POS, RATE, WAVE, FORCE, ENERGY = 0, 2, 4, 6, 8
BODY_WIDTH = 9
OBSERVED = 9
REMOTE_WIDTH = 10
