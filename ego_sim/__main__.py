from ego_sim.cli import main

raise SystemExit(main())
