//! The enumerations carried as integer codes in the messages.

use crate::error::{MsgError, UnknownCode};

macro_rules! code_enum {
    (
        $(#[$meta:meta])*
        $name:ident: $repr:ty {
            $(#[$fmeta:meta])* $first:ident = $first_code:literal
            $(, $(#[$vmeta:meta])* $var:ident = $code:literal)* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        #[repr($repr)]
        pub enum $name {
            $(#[$fmeta])* $first = $first_code,
            $($(#[$vmeta])* $var = $code,)*
        }

        impl $name {
            /// Every variant, in code order.
            pub const ALL: &'static [$name] = &[$name::$first $(, $name::$var)*];
            /// The allowed codes with their meaning, as error messages show them.
            pub const ALLOWED: &'static str = concat!(
                stringify!($first_code), " = ", stringify!($first)
                $(, ", ", stringify!($code), " = ", stringify!($var))*
            );

            /// The integer code.
            pub const fn code(self) -> $repr {
                self as $repr
            }

            /// The variant's name.
            pub const fn name(self) -> &'static str {
                match self {
                    $name::$first => stringify!($first),
                    $($name::$var => stringify!($var),)*
                }
            }
        }

        impl TryFrom<$repr> for $name {
            type Error = MsgError;

            fn try_from(code: $repr) -> Result<Self, MsgError> {
                match code {
                    $first_code => Ok($name::$first),
                    $($code => Ok($name::$var),)*
                    other => Err(MsgError::UnknownCode(UnknownCode {
                        enum_name: stringify!($name),
                        code: u64::from(other),
                        allowed: Self::ALLOWED,
                    })),
                }
            }
        }

        impl From<$name> for $repr {
            fn from(v: $name) -> $repr {
                v as $repr
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

code_enum! {
    /// What a [`JobRequest`](crate::JobRequest) asks of a sim node. Code 0 is unset and refused.
    JobKind: u32 {
        /// Load a checkpoint file as the node's state.
        LoadCheckpoint = 1,
        /// Load a checkpoint as a new branch (fork) of a campaign.
        ForkCheckpoint = 2,
        /// Change the friction coefficient of the contacts.
        SetFriction = 3,
        /// Run a loading stage (preparation, biaxial, probe).
        RunStage = 4,
        /// Write the current state as a checkpoint.
        WriteCheckpoint = 5,
        /// Publish a particle or contact snapshot.
        PublishSnapshot = 6,
        /// Stop the node.
        Shutdown = 7,
        /// Prepare a specimen: gas, isotropic compression, equilibrium.
        Prepare = 8,
        /// Biaxial loading, forking investigation points on the way.
        Biaxial = 9,
        /// Fine equilibration of an investigation point at constant stress.
        HoldPoint = 10,
        /// One stress probe.
        Probe = 11,
    }
}

code_enum! {
    /// Outcome of a job in a [`JobResult`](crate::JobResult). Code 0 is unset and refused.
    JobStatus: u32 {
        /// Done; `detail` holds the JSON result.
        Ok = 1,
        /// Failed while running; `detail` holds the error.
        Failed = 2,
        /// Refused before running (invalid spec, wrong state); `detail` says why.
        Rejected = 3,
        /// Ran to its limit without reaching its equilibrium or convergence criterion.
        NotConverged = 4,
    }
}

code_enum! {
    /// Primary state of a managed node (ROS 2 lifecycle), in [`NodeState`](crate::NodeState).
    Lifecycle: u8 {
        /// Created, not configured.
        Unconfigured = 0,
        /// Configured, not processing.
        Inactive = 1,
        /// Processing.
        Active = 2,
        /// Shut down; about to exit.
        Finalized = 3,
        /// Handling an error.
        ErrorProcessing = 4,
    }
}

code_enum! {
    /// Transition of a [`LifecycleCommand`](crate::LifecycleCommand). Code 0 is unset and
    /// refused.
    LifecycleTransition: u8 {
        /// Answer no control boundary at or after `at_step` (a swap hands over there).
        DeactivateAtStep = 1,
        /// Stop serving now.
        Shutdown = 2,
    }
}

code_enum! {
    /// Severity of an [`Event`](crate::Event), with the levels of `rcl_interfaces/msg/Log`.
    Severity: u8 {
        /// Debugging detail.
        Debug = 10,
        /// Normal operation worth noting (servo attached, swap done).
        Info = 20,
        /// Something unexpected that the node handles (servo lost, paused).
        Warn = 30,
        /// A failure of a job or a component.
        Error = 40,
        /// The node cannot continue.
        Fatal = 50,
    }
}

code_enum! {
    /// Control mode of one strain component in a [`ServoCommand`](crate::ServoCommand).
    ServoMode: u8 {
        /// The component's strain rate is prescribed; the target is a strain rate (1/t0).
        StrainRate = 0,
        /// The component's stress is servo-controlled; the target is a stress (force/length).
        Stress = 1,
    }
}

code_enum! {
    /// What the records after a [`SnapshotHeader`](crate::SnapshotHeader) are. Code 0 is unset
    /// and refused.
    SnapshotKind: u32 {
        /// [`ParticleRecord`](crate::ParticleRecord)s.
        Particles = 1,
        /// [`ContactRecord`](crate::ContactRecord)s.
        Contacts = 2,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip_and_unknown_codes_are_named() {
        for &k in JobKind::ALL {
            assert_eq!(JobKind::try_from(k.code()), Ok(k));
        }
        for &s in Severity::ALL {
            assert_eq!(Severity::try_from(u8::from(s)), Ok(s));
        }
        let e = JobKind::try_from(99).unwrap_err();
        let text = e.to_string();
        assert!(text.contains("JobKind") && text.contains("99"), "{text}");
        assert!(
            text.contains("1 = LoadCheckpoint") && text.contains("11 = Probe"),
            "{text}"
        );
        assert!(JobKind::try_from(0).is_err());
        assert_eq!(Severity::Warn.code(), 30);
        assert_eq!(Lifecycle::ErrorProcessing.code(), 4);
    }
}
